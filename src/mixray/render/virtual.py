"""Virtual objects: meshes, transforms, materials (``render.materials``), and the Mitsuba
scene that ray traces them.

An object is one or more parts, each a shape with one material: a Mitsuba shape
description (PLY, OBJ without a material library, analytic shapes) or the triangle arrays
of an asset that brings its own materials (glTF; OBJ + MTL), placed by the object's
``to_world`` (T R S after the asset's own frame conversion, ``io.gltf``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError
from ..io.meshes import MeshPart
from .environment import euler_xyz_matrix
from .materials import MATERIAL_TYPES, Material, from_metallic_roughness

MESH_FORMATS = (".glb", ".gltf", ".obj", ".ply")
_MITSUBA_LOADERS = {".obj": "obj", ".ply": "ply"}


@dataclass
class Part:
    """One shape of an object and its material: ``shape`` a Mitsuba shape description (with
    its ``to_world``), or a MeshPart placed by ``to_world`` (4 x 4 world-from-object)."""

    shape: dict | MeshPart
    material: Material = field(default_factory=Material)
    name: str = "part"
    to_world: np.ndarray | None = None


@dataclass
class Placement:
    """An object's pose as the scene file gives it: ``translate`` (metres, world),
    ``rotate`` (XYZ Euler degrees, fixed axes), ``scale`` (a number or three)."""

    translate: tuple = (0.0, 0.0, 0.0)
    rotate: tuple = (0.0, 0.0, 0.0)
    scale: float | tuple = 1.0

    def matrix(self) -> np.ndarray:
        return object_matrix(self.translate, self.rotate, self.scale)


@dataclass
class VirtualObject:
    """A virtual object: its parts, the placement they were built with (identity for
    shapes that carry their own ``to_world``), the mesh file, and names for messages."""

    parts: list[Part]
    name: str = "object"
    source: str | None = None  # file the object was described in, for errors
    label: str | None = None  # the user's name for it
    placement: Placement = field(default_factory=Placement)
    mesh: str | None = None
    keyframes: tuple = ()  # ((sequence frame number, Placement), ...) in frame order; () = it stays put

    @classmethod
    def single(cls, shape: dict, material: Material | None = None, **names) -> VirtualObject:
        """An object of one Mitsuba shape description."""
        return cls([Part(shape, material or Material())], **names)

    @property
    def materials(self) -> list[Material]:
        return [p.material for p in self.parts]


def placement_at(obj: VirtualObject, frame: float) -> Placement:
    """The object's placement at sequence frame ``frame``: its keyframes linearly interpolated
    (translate, Euler angles and scale component-wise), held before the first and after the
    last; its own placement where it has none."""
    if not obj.keyframes:
        return obj.placement
    frames = [k for k, _ in obj.keyframes]
    j = int(np.searchsorted(frames, frame, side="right"))
    if j == 0 or j == len(frames):
        return obj.keyframes[max(j - 1, 0)][1]
    (f0, a), (f1, b) = obj.keyframes[j - 1], obj.keyframes[j]
    t = (frame - f0) / (f1 - f0)

    def lerp(x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return tuple(float(v) for v in np.atleast_1d((1 - t) * x + t * y))

    scale = lerp(a.scale, b.scale)
    return Placement(lerp(a.translate, b.translate), lerp(a.rotate, b.rotate), scale[0] if len(scale) == 1 else scale)


def object_matrix(translate=(0, 0, 0), rotate=(0, 0, 0), scale=1.0) -> np.ndarray:
    """World-from-object 4 x 4 = T R S (R: XYZ Euler degrees, fixed axes, as environment.euler_xyz_matrix)."""
    m = np.eye(4)
    m[:3, :3] = euler_xyz_matrix(rotate) @ np.diag(np.broadcast_to(np.asarray(scale, float), 3))
    m[:3, 3] = translate
    return m


def object_transform(translate=(0, 0, 0), rotate=(0, 0, 0), scale=1.0):
    """``object_matrix`` as a Mitsuba to_world."""
    return mi.ScalarTransform4f(object_matrix(translate, rotate, scale).tolist())


def mesh_parts(path: str, to_world: np.ndarray, fld: str = "object.mesh") -> tuple[list[Part], bool]:
    """The parts of a mesh file, and whether they carry the asset's own materials (glTF, OBJ
    + MTL) rather than the default one (PLY, OBJ without a library: loaded by Mitsuba)."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_FORMATS:
        raise InputError(path, fld, f"unsupported mesh format {ext!r}: use one of {list(MESH_FORMATS)}")
    if not os.path.isfile(path):
        raise InputError(path, fld, "file not found")
    if ext in (".glb", ".gltf"):
        from ..io.gltf import read_gltf

        assets = read_gltf(path)
    elif ext == ".obj" and _has_material_library(path):
        from ..io.meshes import read_obj_mtl

        assets = read_obj_mtl(path)
    else:
        if ext == ".ply":  # Mitsuba's reader corrupts memory on a face index past the vertices
            from ..io.ply import check_ply

            check_ply(path, fld)
        to_world_mi = mi.ScalarTransform4f(np.asarray(to_world, float).tolist())
        return [Part({"type": _MITSUBA_LOADERS[ext], "filename": path, "to_world": to_world_mi})], False
    if not assets:
        raise InputError(path, fld, "asset has no triangle primitive")
    parts = [Part(a, from_metallic_roughness(a.pbr), a.name, np.asarray(to_world, float)) for a in assets]
    return parts, True


def _has_material_library(path: str) -> bool:
    """Whether an OBJ names an MTL file that exists beside it."""
    from ..io.meshes import obj_material_library

    library = obj_material_library(path)
    return library is not None and os.path.isfile(os.path.join(os.path.dirname(path), library))


def _mitsuba_mesh(part: Part) -> mi.Mesh:
    """A MeshPart's triangles in the world frame, with smooth normals and UVs."""
    asset, m = part.shape, part.to_world
    linear = m[:3, :3]
    vertices = asset.vertices @ linear.T + m[:3, 3]
    faces = asset.faces[:, ::-1] if asset.flips_winding != (np.linalg.det(linear) < 0) else asset.faces
    mesh = mi.Mesh(
        part.name, len(vertices), len(faces), has_vertex_normals=True, has_vertex_texcoords=asset.uv is not None
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    if asset.uv is not None:
        params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(asset.uv, np.float32).ravel())
    params.update()
    normals = None if asset.normals is None else asset.normals @ np.linalg.inv(linear)
    lengths = None if normals is None else np.linalg.norm(normals, axis=1, keepdims=True)
    if normals is None or np.any(lengths < 1e-12):
        mesh.recompute_vertex_normals()
    else:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(normals / lengths, np.float32).ravel())
        params.update()
    return mesh


def load_part(part: Part, obj: VirtualObject):
    """Instantiate one part's shape with its BSDF (a new instance each call); empty or
    unreadable meshes are errors."""
    where = part.shape.get("filename", obj.source) if isinstance(part.shape, dict) else obj.source
    fld = f"{obj.name}.mesh" if len(obj.parts) == 1 else f"{obj.name}.mesh[{part.name}]"
    if part.material.type not in MATERIAL_TYPES:
        raise InputError(
            obj.source,
            f"{obj.name}.material.type",
            f"unknown material type {part.material.type!r}: use one of {list(MATERIAL_TYPES)}",
        )
    texture = part.material.texture
    if isinstance(texture, str) and not os.path.isfile(texture):
        raise InputError(texture, f"{obj.name}.material.texture", "file not found")
    try:
        if isinstance(part.shape, dict):
            shape = mi.load_dict({**part.shape, "bsdf": part.material.bsdf_dict()})
        else:
            shape = _mitsuba_mesh(part)
            shape.set_bsdf(mi.load_dict(part.material.bsdf_dict()))
    except Exception as exc:
        raise InputError(where, fld, f"cannot load mesh: {exc}") from exc
    if shape.is_mesh() and shape.face_count() == 0:
        raise InputError(where, fld, "mesh has no triangles")
    return shape


def _largest_albedo(material: Material) -> float:
    """An upper bound of k_d: a texture file's is 1 (sRGB-decoded texels lie in [0, 1])."""
    if isinstance(material.texture, np.ndarray):
        return float(material.texture.max())
    return 1.0 if material.texture else float(max(material.albedo))


def load_shapes(obj: VirtualObject) -> list:
    """New Mitsuba shapes of every part of ``obj``."""
    return [load_part(p, obj) for p in obj.parts]


@dataclass
class _RestGeometry:
    """A mesh part's vertices (V x 3, metres) and normals in its object frame (before placement)."""

    positions: np.ndarray
    normals: np.ndarray | None


def _rest_geometry(params, key: str, placement_matrix: np.ndarray) -> _RestGeometry:
    """The part's current world geometry taken back through its placement."""
    inv = np.linalg.inv(placement_matrix)
    world = np.array(params[f"{key}.vertex_positions"], np.float64).reshape(-1, 3)
    normals = None
    if f"{key}.vertex_normals" in params and dr.width(params[f"{key}.vertex_normals"]) == world.size:
        normals = np.array(params[f"{key}.vertex_normals"], np.float64).reshape(-1, 3) @ placement_matrix[:3, :3]
    return _RestGeometry(world @ inv[:3, :3].T + inv[:3, 3], normals)


class VirtualScene:
    """The virtual geometry, ray traced by Mitsuba (Embree on CPU, OptiX on CUDA)."""

    def __init__(self, objects: list[VirtualObject]):
        self.objects = objects
        owners = [(i, p) for i, o in enumerate(objects) for p in o.parts]
        shapes = [load_part(p, objects[i]) for i, p in owners]
        self.scene = mi.load_dict({"type": "scene", **{f"part_{k}": s for k, s in enumerate(shapes)}})
        self._shapes = shapes  # part k's shape
        # Map Mitsuba's shape registry ids (what a hit's ShapePtr holds) to object and part indices.
        ids = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in shapes] if shapes else []
        object_lut, part_lut = (np.zeros(max(ids, default=0) + 1, np.uint32) for _ in range(2))
        for k, sid in enumerate(ids):
            object_lut[sid], part_lut[sid] = owners[k][0], k
        self._object_of_id, self._part_of_id = mi.UInt32(object_lut), mi.UInt32(part_lut)
        self._parts_of = [[k for k, (i, _) in enumerate(owners) if i == j] for j in range(len(objects))]
        self._rest: dict[int, _RestGeometry] = {}
        self.version = 0  # counts in-place moves
        mats = [p.material for _, p in owners] or [Material()]
        spec = np.array([m.specular if m.glossy else (0, 0, 0) for m in mats], np.float32)
        self._specular = mi.Color3f(mi.Float(spec[:, 0]), mi.Float(spec[:, 1]), mi.Float(spec[:, 2]))
        self._exponent = mi.Float(np.array([m.exponent for m in mats], np.float32))
        self._glossy = mi.Bool(np.array([m.glossy for m in mats]))
        self.any_glossy = any(p.material.glossy for _, p in owners)
        self._update_bounds()

    def _update_bounds(self) -> None:
        """The world box around every part (metres), as opaque device values: rays that miss
        it skip the ray-tracing call, and a moved object changes no kernel."""
        boxes = [(np.array(s.bbox().min, float), np.array(s.bbox().max, float)) for s in self._shapes]
        lo = np.min([b[0] for b in boxes], axis=0) if boxes else np.full(3, np.inf)
        hi = np.max([b[1] for b in boxes], axis=0) if boxes else np.full(3, -np.inf)
        self._box_min = mi.Point3f(*(dr.opaque(mi.Float, float(x)) for x in lo))
        self._box_max = mi.Point3f(*(dr.opaque(mi.Float, float(x)) for x in hi))

    def may_hit(self, ray, active):
        """``active`` rays that meet the box around the virtual geometry (slab test)."""
        inv_d = dr.rcp(ray.d)
        t0, t1 = (self._box_min - ray.o) * inv_d, (self._box_max - ray.o) * inv_d
        t_near, t_far = dr.max(dr.minimum(t0, t1)), dr.min(dr.maximum(t0, t1))
        return active & (t_far >= dr.maximum(t_near, 0.0))

    @property
    def empty(self) -> bool:
        return not self.objects

    def move(self, index: int, placement: Placement) -> None:
        """Give object ``index`` a new placement in place: its meshes' vertices and normals
        (or an analytic shape's ``to_world``) are rewritten through ``mi.traverse``, so the
        acceleration structure is refitted and no kernel is recompiled."""
        obj = self.objects[index]
        delta = placement.matrix() @ np.linalg.inv(obj.placement.matrix())
        params = mi.traverse(self.scene)
        for k in self._parts_of[index]:
            key = f"part_{k}"
            if f"{key}.vertex_positions" in params:
                rest = self._rest.setdefault(k, _rest_geometry(params, key, obj.placement.matrix()))
                to_world = placement.matrix()
                linear = to_world[:3, :3]
                params[f"{key}.vertex_positions"] = mi.Float(
                    (rest.positions @ linear.T + to_world[:3, 3]).astype(np.float32).ravel()
                )
                if rest.normals is not None:
                    n = rest.normals @ np.linalg.inv(linear)
                    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
                    params[f"{key}.vertex_normals"] = mi.Float(n.astype(np.float32).ravel())
            else:
                current = np.array(params[f"{key}.to_world"].matrix, np.float64).reshape(4, 4)
                params[f"{key}.to_world"] = mi.ScalarTransform4f((delta @ current).tolist())
        params.update()
        obj.placement = placement
        self._update_bounds()
        self.version += 1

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

    def bounding_spheres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per object, the sphere around its parts' world bounding box (centres K x 3, radii
        K, metres) and its largest diffuse albedo (K; a texture's largest texel)."""
        shapes = self._shapes
        centres, radii, albedo = [], [], []
        for parts in self._parts_of:
            lo = np.min([np.array(shapes[k].bbox().min, float) for k in parts], axis=0)
            hi = np.max([np.array(shapes[k].bbox().max, float) for k in parts], axis=0)
            centres.append((lo + hi) / 2)
            radii.append(np.linalg.norm(hi - lo) / 2)
        for obj in self.objects:
            albedo.append(max(_largest_albedo(m) for m in obj.materials))
        return np.array(centres).reshape(-1, 3), np.array(radii), np.array(albedo)

    def intersect(self, ray, active):
        """Algorithm 1's trace_primary_ray_optix / trace_optix_iray: the full surface
        interaction (Embree on a CPU, OptiX on a GPU)."""
        return self.scene.ray_intersect(ray, active=self.may_hit(ray, active))

    def hit_distance(self, ray, active):
        """Algorithm 1's trace_optix_sray: distance (m) to the nearest virtual hit, +inf if none."""
        active = self.may_hit(ray, active)
        pi = self.scene.ray_intersect_preliminary(ray, active=active)
        return dr.select(active & pi.is_valid(), pi.t, dr.inf)

    def object_index(self, si, active):
        """Index (mi.UInt32) in ``objects`` of the object each virtual hit lies on."""
        return dr.gather(mi.UInt32, self._object_of_id, dr.reinterpret_array(mi.UInt32, si.shape), active)

    def material(self, si, active):
        """(k_d, k_s, exponent, is_glossy) at virtual hits."""
        k_d = si.bsdf().eval_diffuse_reflectance(si, active)
        part = dr.gather(mi.UInt32, self._part_of_id, dr.reinterpret_array(mi.UInt32, si.shape), active)
        k_s = dr.gather(mi.Color3f, self._specular, part, active)
        exponent = dr.gather(mi.Float, self._exponent, part, active)
        glossy = dr.gather(mi.Bool, self._glossy, part, active)
        return mi.Color3f(dr.select(active, k_d, 0.0)), k_s, exponent, glossy
