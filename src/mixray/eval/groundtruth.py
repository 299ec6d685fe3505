"""Ground truth: synthetic "real" scenes of known geometry, path traced in full with Mitsuba.

For each scene (``SCENES``):
* the camera image L_cam = Mitsuba ``path`` of the real-only scene (diffuse real surfaces,
  every bounce: ``MAX_DEPTH``), in environment radiance units (so the capture's exposure
  is 1), as a camera photographs the real room;
* the exact z-depth through each pixel centre (our camera model, the same rays);
* the ground-truth composite = Mitsuba ``path`` of real + virtual, every bounce too.
``build(name, folder)`` writes them as ``color.exr``, ``depth.exr`` and ``groundtruth.exr``
next to the scene's mixray scene file (``examples/groundtruth/NAME/scene.toml``), which
names the virtual objects, the environment and the camera; the real geometry lives here.

Conventions shared with the renderer: world = OpenCV-style frame (metres, y down); our
camera pixel centres at integer (u, v); environment frame as in render/environment.py.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from ..io.atomic import atomic_outputs
from ..io.images import write_exr
from ..io.scene_file import load_scene_parts
from ..render.camera import Intrinsics, pixel_centre_rays
from ..render.environment import euler_xyz_matrix
from ..render.virtual import load_shapes
from .peers import material_bsdf, mitsuba_envmap, mitsuba_sensor

# Mitsuba path length: unlimited, Russian roulette from the fifth bounce (Mitsuba's default,
# what a user's path tracer runs): the truth is physics, every bounce of light.
MAX_DEPTH = -1


# --- the scenes ----------------------------------------------------------------------------


def _diffuse(rgb=None, checker=None):
    if checker is not None:
        c0, c1, scale = checker
        return {
            "type": "diffuse",
            "reflectance": {
                "type": "checkerboard",
                "color0": {"type": "rgb", "value": c0},
                "color1": {"type": "rgb", "value": c1},
                "to_uv": _scalar_transform(np.diag([scale, scale, 1, 1])),
            },
        }
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(rgb)}}


def _scalar_transform(m):
    return mi.ScalarTransform4f(np.asarray(m, float).tolist())


def _trs(translate=(0, 0, 0), rotate=(0, 0, 0), scale=(1, 1, 1)):
    m = np.eye(4)
    m[:3, :3] = euler_xyz_matrix(rotate) @ np.diag(np.broadcast_to(np.asarray(scale, float), 3))
    m[:3, 3] = translate
    return _scalar_transform(m)


def _floor(y, size, bsdf):
    """A horizontal rectangle at height y (world y down), facing up (-y)."""
    return {"type": "rectangle", "to_world": _trs((0, y, 2.0), (90, 0, 0), (size, size, 1)), "bsdf": bsdf}


def _box(centre, half, bsdf, yaw=0.0):
    return {"type": "cube", "to_world": _trs(centre, (0, yaw, 0), half), "bsdf": bsdf}


def desk_real() -> dict:
    """Table top (checker wood-ish), back wall, two boxes and a stack of books."""
    return {
        "table": _floor(0.35, 2.0, _diffuse(checker=([0.55, 0.38, 0.22], [0.45, 0.30, 0.17], 16.0))),
        "wall": {
            "type": "rectangle",
            "to_world": _trs((0, -0.6, 2.6), (0, 180, 0), (2.0, 1.0, 1)),
            "bsdf": _diffuse([0.7, 0.7, 0.65]),
        },
        "box_red": _box((-0.45, 0.25, 1.9), (0.12, 0.10, 0.12), _diffuse([0.7, 0.15, 0.12]), yaw=20),
        "box_blue": _box((0.5, 0.22, 2.2), (0.10, 0.13, 0.10), _diffuse([0.15, 0.3, 0.7]), yaw=-15),
        "book_1": _box((0.05, 0.335, 2.25), (0.16, 0.015, 0.11), _diffuse([0.2, 0.55, 0.25]), yaw=10),
        "book_2": _box((0.06, 0.305, 2.25), (0.15, 0.015, 0.105), _diffuse([0.8, 0.75, 0.3]), yaw=-5),
    }


def outdoor_real() -> dict:
    """Grey-green ground and a tall pillar whose sun shadow falls on the virtual objects."""
    return {
        "ground": _floor(1.0, 6.0, _diffuse(checker=([0.35, 0.33, 0.28], [0.3, 0.32, 0.25], 24.0))),
        "pillar": _box((-0.35, 0.6, 2.3), (0.08, 0.4, 0.08), _diffuse([0.6, 0.58, 0.55])),
    }


def curved_real() -> dict:
    """A floor and wall with two real cylinders (capped) and a real sphere around the virtual objects."""

    def cylinder(x, z, r, h, rgb):
        bsdf = _diffuse(rgb)
        return {"type": "cylinder", "p0": [x, 0.4, z], "p1": [x, 0.4 - h, z], "radius": r, "bsdf": bsdf}

    return {
        "floor": _floor(0.4, 2.0, _diffuse([0.6, 0.6, 0.6])),
        "wall": {
            "type": "rectangle",
            "to_world": _trs((0, -0.6, 3.0), (0, 180, 0), (2.5, 1.0, 1)),
            "bsdf": _diffuse([0.65, 0.68, 0.7]),
        },
        "cyl_a": cylinder(-0.35, 1.9, 0.1, 0.35, [0.75, 0.3, 0.2]),
        "cap_a": {
            "type": "disk",
            "to_world": _trs((-0.35, 0.05, 1.9), (90, 0, 0), (0.1, 0.1, 1)),
            "bsdf": _diffuse([0.75, 0.3, 0.2]),
        },
        "cyl_b": cylinder(0.4, 2.1, 0.12, 0.3, [0.2, 0.5, 0.75]),
        "cap_b": {
            "type": "disk",
            "to_world": _trs((0.4, 0.1, 2.1), (90, 0, 0), (0.12, 0.12, 1)),
            "bsdf": _diffuse([0.2, 0.5, 0.75]),
        },
        "sphere": {"type": "sphere", "center": [0.05, 0.28, 2.35], "radius": 0.12, "bsdf": _diffuse([0.8, 0.8, 0.75])},
    }


@dataclass
class GroundTruthScene:
    real: callable  # () -> dict of Mitsuba shapes (world frame, diffuse)
    intrinsics: Intrinsics = field(default_factory=lambda: Intrinsics(520.0, 520.0, 159.5, 119.5))
    width: int = 320
    height: int = 240
    pitch_deg: float = 20.0  # camera at the origin looking down by this angle (y down)


SCENES = {
    "desk": GroundTruthScene(desk_real, pitch_deg=12.0),
    "outdoor": GroundTruthScene(outdoor_real, pitch_deg=22.0),
    "curved": GroundTruthScene(curved_real, pitch_deg=10.0),
}


def camera_pose(pitch_deg: float) -> np.ndarray:
    """Camera-to-world: at the origin, forward tilted down (towards world +y) by pitch."""
    a = np.radians(pitch_deg)
    m = np.eye(4)
    m[:3, :3] = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    return m


def mitsuba_scene(gt: GroundTruthScene, environment, objects=(), spp: int = 16, max_depth: int = MAX_DEPTH):
    """Real shapes (+ virtual objects, each with its material) under the environment."""
    shapes = dict(gt.real())
    for i, obj in enumerate(objects):
        for k, (part, shape) in enumerate(zip(obj.parts, load_shapes(obj))):
            shape.set_bsdf(mi.load_dict(material_bsdf(part.material)))
            shapes[f"virtual_{i}_{k}"] = shape
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": max_depth, "hide_emitters": False},
            "sensor": mitsuba_sensor(gt.intrinsics, camera_pose(gt.pitch_deg), gt.width, gt.height, spp),
            "env": mitsuba_envmap(environment),
            **shapes,
        }
    )


def real_scene(gt: GroundTruthScene):
    """The real shapes alone, for ray casts."""
    return mi.load_dict({"type": "scene", **gt.real()})


def exact_depth(gt: GroundTruthScene) -> np.ndarray:
    """z-depth (metres) of the real surfaces through our pixel centres; 0 where a ray misses."""
    scene = real_scene(gt)
    origin, direction, dir_cam_z = pixel_centre_rays(gt.intrinsics, camera_pose(gt.pitch_deg), gt.width, gt.height)
    si = scene.ray_intersect(mi.Ray3f(origin, direction))
    z = dr.select(si.is_valid(), si.t * dir_cam_z, 0.0)
    return np.array(z, dtype=np.float32).reshape(gt.height, gt.width)


def render_image(scene, spp: int, seed: int = 0) -> np.ndarray:
    """Mitsuba render as H x W x 3 float32 (radiance), in passes of <= 256 spp."""
    passes = max(1, int(np.ceil(spp / 256)))
    per = spp // passes
    acc = None
    for p in range(passes):
        img = np.array(mi.render(scene, spp=per, seed=seed * 1000 + p), dtype=np.float64)
        acc = img if acc is None else acc + img
    return (acc / passes).astype(np.float32)[..., :3]


def build(name: str, folder: str, spp: int = 4096, progress=print) -> dict:
    """Write color.exr (L_cam), depth.exr and groundtruth.exr for scene ``name`` into
    ``folder`` (which holds its scene.toml); returns what was written."""
    gt = SCENES[name]
    environment, objects = load_scene_parts(os.path.join(folder, "scene.toml"))
    progress(f"{name}: exact depth")
    depth = exact_depth(gt)
    if np.any(depth <= 0):
        raise ValueError(f"{name}: {int((depth <= 0).sum())} pixels see no real surface")
    progress(f"{name}: L_cam, real only, {spp} spp")
    l_cam = render_image(mitsuba_scene(gt, environment, (), spp), spp, seed=1)
    progress(f"{name}: ground truth composite, {spp} spp")
    truth = render_image(mitsuba_scene(gt, environment, objects, spp), spp, seed=2)
    with atomic_outputs(folder) as stage:
        write_exr(os.path.join(stage, "color.exr"), {"": l_cam})
        write_exr(os.path.join(stage, "depth.exr"), {"Y": depth})
        write_exr(os.path.join(stage, "groundtruth.exr"), {"": truth})
    return {"depth_range_m": [float(depth.min()), float(depth.max())], "spp": spp}
