"""Virtual objects: meshes, transforms, materials, and the Mitsuba scene that ray traces them.

Materials (reflectance per colour channel, unitless):
* ``diffuse``: Lambertian, albedo k_d (constant or a UV texture, sRGB-decoded).
* ``phong``: k_d / pi + k_s (n + 2) / (2 pi) cos^n(alpha), the energy-normalised modified
  Phong lobe, alpha the angle between the incident direction and the mirror direction
  of the view vector. The diffuse part goes to the irradiance buffers, the lobe to the
  glossy radiance buffer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError
from .environment import euler_xyz_matrix

MESH_LOADERS = {".obj": "obj", ".ply": "ply"}
MATERIAL_TYPES = ("diffuse", "phong")


@dataclass
class Material:
    type: str = "diffuse"
    albedo: tuple = (0.8, 0.8, 0.8)
    texture: str | None = None
    exponent: float = 32.0
    specular: tuple = (0.0, 0.0, 0.0)

    @property
    def glossy(self) -> bool:
        return self.type == "phong" and max(self.specular) > 0

    def bsdf_dict(self) -> dict:
        """Mitsuba diffuse BSDF carrying k_d (its reflectance is looked up at hits)."""
        if self.texture:
            reflectance = {"type": "bitmap", "filename": self.texture, "raw": False}
        else:
            reflectance = {"type": "rgb", "value": [float(c) for c in self.albedo]}
        return {"type": "diffuse", "reflectance": reflectance}


@dataclass
class VirtualObject:
    """A Mitsuba shape description (with ``to_world``) and its material."""

    shape: dict
    material: Material = field(default_factory=Material)
    name: str = "object"
    source: str | None = None  # file the object was described in, for errors
    label: str | None = None  # the user's name for it


def object_transform(translate=(0, 0, 0), rotate=(0, 0, 0), scale=1.0):
    """Mitsuba to_world = T R S (R: XYZ Euler degrees, fixed axes, as environment.euler_xyz_matrix)."""
    m = np.eye(4)
    m[:3, :3] = euler_xyz_matrix(rotate) @ np.diag(np.broadcast_to(np.asarray(scale, float), 3))
    m[:3, 3] = translate
    return mi.ScalarTransform4f(m.tolist())


def mesh_shape(path: str, to_world, fld: str = "object.mesh") -> dict:
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_LOADERS:
        raise InputError(path, fld, f"unsupported mesh format {ext!r}: use one of {sorted(MESH_LOADERS)}")
    if not os.path.isfile(path):
        raise InputError(path, fld, "file not found")
    return {"type": MESH_LOADERS[ext], "filename": path, "to_world": to_world}


def load_shape(obj: VirtualObject):
    """Instantiate one object's shape with its BSDF; empty or unreadable meshes are errors."""
    where = obj.shape.get("filename", obj.source)
    if obj.material.type not in MATERIAL_TYPES:
        raise InputError(
            obj.source,
            f"{obj.name}.material.type",
            f"unknown material type {obj.material.type!r}: use one of {list(MATERIAL_TYPES)}",
        )
    if obj.material.texture and not os.path.isfile(obj.material.texture):
        raise InputError(obj.material.texture, f"{obj.name}.material.texture", "file not found")
    try:
        shape = mi.load_dict({**obj.shape, "bsdf": obj.material.bsdf_dict()})
    except Exception as exc:
        raise InputError(where, f"{obj.name}.mesh", f"cannot load mesh: {exc}") from exc
    if shape.is_mesh() and shape.face_count() == 0:
        raise InputError(where, f"{obj.name}.mesh", "mesh has no triangles")
    return shape


class VirtualScene:
    """The virtual geometry, ray traced by Mitsuba (Embree on CPU, OptiX on CUDA)."""

    def __init__(self, objects: list[VirtualObject]):
        self.objects = objects
        shapes = [load_shape(o) for o in objects]
        self.scene = mi.load_dict({"type": "scene", **{f"object_{i}": s for i, s in enumerate(shapes)}})
        # Map Mitsuba's shape registry ids (what a hit's ShapePtr holds) to object indices.
        ids = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in shapes] if shapes else []
        lut = np.zeros(max(ids, default=0) + 1, np.uint32)
        for i, sid in enumerate(ids):
            lut[sid] = i
        self._object_of_id = mi.UInt32(lut)
        mats = [o.material for o in objects] or [Material()]
        spec = np.array([m.specular if m.glossy else (0, 0, 0) for m in mats], np.float32)
        self._specular = mi.Color3f(mi.Float(spec[:, 0]), mi.Float(spec[:, 1]), mi.Float(spec[:, 2]))
        self._exponent = mi.Float(np.array([m.exponent for m in mats], np.float32))
        self._glossy = mi.Bool(np.array([m.glossy for m in mats]))
        self.any_glossy = any(m.glossy for m in mats[: len(objects)])

    @property
    def empty(self) -> bool:
        return not self.objects

    def screen_footprint(self, intr, cam_to_world: np.ndarray, shape_hw) -> np.ndarray:
        """Pixels (H x W bool) that a virtual surface may cover: the union of the objects'
        world bounding boxes projected to the image, one pixel wider on every side; all
        pixels where a box reaches behind the camera. It depends on the geometry alone, not
        on any sample, so what is estimated over it stays unbiased."""
        h, w = shape_hw
        mask = np.zeros((h, w), bool)
        world_to_cam = np.linalg.inv(cam_to_world)
        for shape in self.scene.shapes():
            box = shape.bbox()
            lo, hi = np.array(box.min, float), np.array(box.max, float)
            corners = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
            cam = corners @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
            if (cam[:, 2] <= 1e-6).any():
                mask[:] = True
                break
            u, v = intr.project(cam[:, 0], cam[:, 1], cam[:, 2])
            c0, c1 = int(np.floor(u.min())) - 1, int(np.ceil(u.max())) + 1  # pixel centres are integers
            r0, r1 = int(np.floor(v.min())) - 1, int(np.ceil(v.max())) + 1
            mask[max(r0, 0) : max(min(r1 + 1, h), 0), max(c0, 0) : max(min(c1 + 1, w), 0)] = True
        return mask

    def intersect(self, ray, active):
        """Algorithm 1's trace_primary_ray_optix / trace_optix_iray: the full surface
        interaction (Embree on a CPU, OptiX on a GPU)."""
        return self.scene.ray_intersect(ray, active=active)

    def hit_distance(self, ray, active):
        """Algorithm 1's trace_optix_sray: distance (m) to the nearest virtual hit, +inf if none."""
        pi = self.scene.ray_intersect_preliminary(ray, active=active)
        return dr.select(active & pi.is_valid(), pi.t, dr.inf)

    def object_index(self, si, active):
        """Index (mi.UInt32) in ``objects`` of the object each virtual hit lies on."""
        return dr.gather(mi.UInt32, self._object_of_id, dr.reinterpret_array(mi.UInt32, si.shape), active)

    def material(self, si, active):
        """(k_d, k_s, exponent, is_glossy) at virtual hits."""
        k_d = si.bsdf().eval_diffuse_reflectance(si, active)
        obj = self.object_index(si, active)
        k_s = dr.gather(mi.Color3f, self._specular, obj, active)
        exponent = dr.gather(mi.Float, self._exponent, obj, active)
        glossy = dr.gather(mi.Bool, self._glossy, obj, active)
        return mi.Color3f(dr.select(active, k_d, 0.0)), k_s, exponent, glossy
