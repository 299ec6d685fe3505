"""The pinhole camera model and the frames it links, for NumPy and Dr.Jit arrays alike.

* Camera frame: OpenCV convention, x right, y down, z forward, metres; pixel (i, j)'s
  centre is at (i, j).
* World frame: the capture's camera frame at identity pose (``cam_to_world``, 4 x 4).
* Depth is z-depth along the optical axis, not distance along the ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels: focal lengths ``fx``, ``fy`` and principal point ``cx``, ``cy``."""

    fx: float
    fy: float
    cx: float
    cy: float

    def validate(self, file=None, field="intrinsics") -> None:
        vals = np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)
        if not np.all(np.isfinite(vals)):
            raise InputError(file, field, f"intrinsics must be finite numbers, got {vals.tolist()}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(file, field, f"focal lengths fx, fy must be positive, got {self.fx}, {self.fy}")

    def project(self, x, y, z):
        """Camera-frame point components (metres; NumPy or Dr.Jit) -> continuous pixel
        coordinates (u, v)."""
        return self.fx * x / z + self.cx, self.fy * y / z + self.cy

    def project_inv_z(self, x, y, inv_z):
        """``project`` with the reciprocal depth given (1 / metres): the march's hot loop
        takes one reciprocal for both axes."""
        return self.fx * x * inv_z + self.cx, self.fy * y * inv_z + self.cy

    def image_plane(self, width: int, height: int, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
        """Per pixel centre (H x W each), x / z and y / z of the camera-frame points it sees."""
        u, v = np.meshgrid(np.arange(width, dtype=dtype), np.arange(height, dtype=dtype))
        return (u - self.cx) / self.fx, (v - self.cy) / self.fy


def pose_to_matrix(pose) -> np.ndarray:
    """TUM pose ``tx ty tz qx qy qz qw`` (camera-to-world) as a 4 x 4 matrix."""
    tx, ty, tz, qx, qy, qz, qw = (float(v) for v in pose)
    q = np.array([qx, qy, qz, qw])
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < 1e-8:
        raise ValueError("pose quaternion must be non-zero and finite")
    qx, qy, qz, qw = q / norm
    rot = np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = (tx, ty, tz)
    return m


def backproject(depth_m: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Camera-frame points (H x W x 3, metres) of a z-depth map (metres)."""
    xn, yn = intr.image_plane(depth_m.shape[1], depth_m.shape[0])
    return np.stack([xn * depth_m, yn * depth_m, depth_m], axis=-1)


def pixel_directions(intr: Intrinsics, width: int, height: int) -> np.ndarray:
    """Unit camera-frame ray directions through the pixel centres (H x W x 3, float64)."""
    xn, yn = intr.image_plane(width, height, np.float64)
    d = np.stack([xn, yn, np.ones_like(xn)], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def face_against(n, d):
    """Normals ``n`` turned against directions ``d`` (towards whoever looks along ``d``):
    unit 3-vectors, NumPy (... x 3) or Dr.Jit."""
    if isinstance(n, np.ndarray):
        return np.where((np.sum(n * d, axis=-1) > 0)[..., None], -n, n)
    return dr.select(dr.dot(n, d) > 0, -n, n)


def kernel_vector(values):
    """A constant 3-vector as kernel parameters (``dr.opaque``), not literals compiled into
    the kernel: a new camera pose compiles no new kernel."""
    return mi.Vector3f(*(dr.opaque(mi.Float, float(v)) for v in values))


def rotate(mat: np.ndarray, v):
    """Apply the 3 x 3 part of ``mat`` to Dr.Jit vectors ``v`` (its entries kernel parameters)."""
    r = [[dr.opaque(mi.Float, float(x)) for x in row] for row in np.asarray(mat, dtype=np.float64)[:3, :3]]
    return mi.Vector3f(
        r[0][0] * v.x + r[0][1] * v.y + r[0][2] * v.z,
        r[1][0] * v.x + r[1][1] * v.y + r[1][2] * v.z,
        r[2][0] * v.x + r[2][1] * v.y + r[2][2] * v.z,
    )


def transform_point(mat: np.ndarray, p):
    """Apply the 4 x 4 rigid transform ``mat`` to Dr.Jit points ``p``."""
    return mi.Point3f(rotate(mat, p) + kernel_vector(mat[:3, 3]))


def camera_rays(intr: Intrinsics, cam_to_world: np.ndarray, px, py):
    """World-space rays through image positions ``(px, py)`` (pixels, continuous, Dr.Jit):
    (origin, unit direction, the direction's camera-frame z); a distance t along the ray
    is the z-depth ``t * dir_cam_z``."""
    d_cam = dr.normalize(mi.Vector3f((px - intr.cx) / intr.fx, (py - intr.cy) / intr.fy, 1.0))
    origin = mi.Point3f(kernel_vector(cam_to_world[:3, 3]))
    return origin, rotate(cam_to_world, d_cam), d_cam.z


def pixel_centre_rays(intr: Intrinsics, cam_to_world: np.ndarray, width: int, height: int):
    """``camera_rays`` through every pixel centre, row-major (pixel i at column i % width)."""
    index = dr.arange(mi.UInt32, width * height)
    return camera_rays(intr, cam_to_world, mi.Float(index % width), mi.Float(index // width))
