"""Mesh assets read as triangle arrays with their own materials (glTF, OBJ + MTL).

PLY and OBJ files without a material library are loaded by Mitsuba itself
(``render.virtual.mesh_parts``); what this module reads comes back as ``MeshPart``s in the
asset's own frame, one per primitive / material group.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..render.materials import MetallicRoughness

MAX_MESH_ELEMENTS = 1 << 26  # vertices, indices or faces of one primitive (64 M)


@dataclass
class MeshPart:
    """One primitive: ``vertices`` (V x 3, metres, asset frame), ``faces`` (F x 3 uint32),
    optional ``normals`` (V x 3, asset frame, not normalised) and ``uv`` (V x 2; v = 0 at the
    texture's top row, as glTF and Mitsuba), its material as glTF metallic-roughness, and
    whether its transform mirrors (then the faces' winding is reversed on build)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    uv: np.ndarray | None
    pbr: MetallicRoughness
    flips_winding: bool = False


def obj_material_library(path: str) -> str | None:
    """The ``mtllib`` an OBJ file names, or None."""
    with open(path, "rb") as fh:
        for line in fh:
            if line.startswith(b"mtllib"):
                return line[6:].strip().decode("utf-8", "replace") or None
    return None


def read_obj_mtl(path: str) -> list[MeshPart]:
    """An OBJ with its MTL through trimesh, one part per material: ``Kd`` and ``map_Kd``
    (their product, sRGB-decoded) become a diffuse base colour; other MTL keys are ignored
    with a warning."""
    import trimesh

    try:
        loaded = trimesh.load(path, force="scene", process=False)
    except Exception as exc:
        raise InputError(path, None, f"cannot read OBJ: {exc}".splitlines()[0]) from exc
    parts, ignored = [], set()
    for name, geom in loaded.geometry.items():
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        uv, pbr = None, MetallicRoughness((0.8, 0.8, 0.8), metallic=0.0, roughness=1.0)
        material = getattr(geom.visual, "material", None)
        if material is not None:
            try:
                uv, pbr = _mtl_material(geom, material, ignored, path)
            except (OSError, SyntaxError, ValueError) as exc:  # map_Kd decodes lazily: PIL fails here
                raise InputError(path, f"mtl.map_Kd ({name})", f"cannot read the texture: {exc}") from exc
        vertices, faces = np.asarray(geom.vertices, np.float64), np.asarray(geom.faces, np.uint32)
        parts.append(MeshPart(name, vertices, faces, np.asarray(geom.vertex_normals, np.float64), uv, pbr))
    if ignored:
        warnings.warn(f"{path}: MTL keys {sorted(ignored)} ignored (only Kd and map_Kd are used)", stacklevel=2)
    if not parts:
        raise InputError(path, None, "OBJ has no triangles")
    return parts


def _mtl_material(geom, material, ignored: set, path: str) -> tuple[np.ndarray | None, MetallicRoughness]:
    """(uv with v = 0 at the top row, diffuse metallic-roughness) of a trimesh MTL material;
    ``Kd`` is a linear reflectance, ``map_Kd`` an sRGB image."""
    from .images import srgb_to_linear

    keys = getattr(material, "kwargs", None) or {}
    kd = np.asarray(keys.get("kd", (0.8, 0.8, 0.8)), np.float64).ravel()[:3]
    if kd.size != 3 or not np.all(np.isfinite(kd)):
        raise InputError(path, "mtl.Kd", f"expected 3 finite numbers, got {keys.get('kd')!r}")
    ignored.update(k for k in keys if k.lower() not in ("kd", "map_kd", "newmtl", "illum", "ka"))
    texture, uv = None, None
    image = getattr(material, "image", None)
    geom_uv = getattr(geom.visual, "uv", None)
    geom_uv = None if geom_uv is None else np.asarray(geom_uv, np.float64)
    if geom_uv is not None and (geom_uv.shape != (len(geom.vertices), 2) or not np.all(np.isfinite(geom_uv))):
        raise InputError(path, "vt", f"expected one finite (u, v) per vertex, got shape {geom_uv.shape}")
    if image is not None and geom_uv is not None:
        texture = (srgb_to_linear(np.asarray(image.convert("RGB"), np.float32) / 255.0) * kd).astype(np.float32)
        uv = np.column_stack([geom_uv[:, 0], 1.0 - geom_uv[:, 1]])  # OBJ's v runs up from the bottom row
    return uv, MetallicRoughness(tuple(kd), texture, metallic=0.0, roughness=1.0)
