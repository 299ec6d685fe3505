"""Placing objects on the real surface: the surface point and normal under a pixel (from the
real-world map), an object's vertices in its own frame, and the translation that sets the
object's lowest point along the normal onto the surface."""

from __future__ import annotations

from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from ..errors import InputError
from ..io.meshes import MeshPart
from ..render.camera import backproject
from ..render.environment import euler_xyz_matrix
from ..render.virtual import Placement

MAX_VERTICES = 20000  # an object's vertices kept for placing (every k-th beyond this)


@dataclass
class SurfaceMap:
    """The real surface of the frame on show: world points (H x W x 3, metres) and unit world normals."""

    position_world: np.ndarray
    normal_world: np.ndarray

    def at(self, x: float, y: float, where: str) -> tuple[np.ndarray, np.ndarray]:
        """(point, normal) seen at (x, y), fractions of the image's width and height in [0, 1]."""
        for key, v in (("x", x), ("y", y)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
                raise InputError(where, key, f"expected a fraction of the image in [0, 1], got {v!r}")
        h, w = self.position_world.shape[:2]
        u, v = min(int(x * w), w - 1), min(int(y * h), h - 1)  # the pixel whose area holds the point
        return self.position_world[v, u].astype(np.float64), self.normal_world[v, u].astype(np.float64)


def surface_at(renderer) -> SurfaceMap:
    """The SurfaceMap of a renderer's real-world map (hole-filled, smoothed depth; its normals)."""
    realmap = renderer.realmap
    cam_to_world = renderer.scene.capture.cam_to_world
    points = backproject(realmap.depth_filled_m, realmap.intr) @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]
    return SurfaceMap(points.astype(np.float32), renderer.normal_world())


def object_frame_vertices(obj) -> np.ndarray:
    """The object's vertices (N x 3, metres) in its own frame, before its placement: parts
    loaded by Mitsuba are read back and taken through the inverse of the placement they were
    built with; analytic shapes give their bounding box's corners."""
    inverse = np.linalg.inv(obj.placement.matrix())
    points = []
    for part in obj.parts:
        if isinstance(part.shape, MeshPart):
            m = part.to_world
            world = part.shape.vertices @ m[:3, :3].T + m[:3, 3]
        else:
            shape = mi.load_dict(part.shape)
            params = mi.traverse(shape)
            if "vertex_positions" in params:
                world = np.array(params["vertex_positions"], np.float64).reshape(-1, 3)
            else:
                box = shape.bbox()
                lo, hi = np.array(box.min, float), np.array(box.max, float)
                world = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
        points.append(np.asarray(world, np.float64) @ inverse[:3, :3].T + inverse[:3, 3])
    v = np.concatenate(points)
    return v[:: max(1, len(v) // MAX_VERTICES)]


def aligned_rotate(placement: Placement, normal: np.ndarray) -> list:
    """XYZ Euler degrees (fixed axes, as ``rotate``) of the placement's rotation turned by the
    least rotation that takes the object's up axis (its +y, the OBJ / glTF convention) onto
    the unit ``normal``."""
    from scipy.spatial.transform import Rotation

    rotation = euler_xyz_matrix(placement.rotate)
    up, n = rotation[:, 1], normal / max(np.linalg.norm(normal), 1e-12)
    axis = np.cross(up, n)
    angle = np.arctan2(np.linalg.norm(axis), float(up @ n))
    if np.linalg.norm(axis) < 1e-12:  # parallel, or opposite: turn about any axis across up
        axis = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 0.0, 1.0])
    turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    return [float(a) for a in Rotation.from_matrix(turn @ rotation).as_euler("xyz", degrees=True)]


def drop_on_surface(rest: np.ndarray, placement: Placement, point: np.ndarray, normal: np.ndarray) -> list:
    """The translate (world metres) that puts the object (``rest``: its object-frame vertices,
    kept rotation and scale) with its bounding-box centre above ``point`` along the unit
    ``normal`` and its lowest vertex along the normal on the surface plane through ``point``."""
    n = normal / max(np.linalg.norm(normal), 1e-12)
    linear = placement.matrix()[:3, :3]
    v = rest @ linear.T  # about the object's origin, in world axes
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    lowest = float((v @ n).min())
    translate = point - (centre - (centre @ n) * n) - lowest * n
    return [float(t) for t in translate]
