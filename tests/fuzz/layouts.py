"""Small valid inputs of the formats whose readers landed with their own fixtures: OBJ + MTL
with a texture, a .gltf JSON with an external .bin, and the Open3D and ScanNet capture
layouts (at the fuzz's tiny sizes, in the layouts' own file formats)."""

from __future__ import annotations

import functools
import json

import numpy as np

from .files import DEPTH_SCALE, SIZES, TETRA_F, TETRA_V, color_image, depth_image, png


def obj_with_mtl() -> dict[str, bytes]:
    """tetra_mtl.obj naming tetra.mtl (one material with Kd, one with map_Kd tex.png)."""
    v = "".join(f"v {x} {y} {z}\n" for x, y, z in TETRA_V)
    vt = "vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
    faces = [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}\n" for a, b, c in TETRA_F]
    text = "mtllib tetra.mtl\n" + v + vt + "usemtl red\n" + "".join(faces[:2]) + "usemtl tex\n" + "".join(faces[2:])
    mtl = "newmtl red\nKd 0.5 0.1 0.1\nKs 0.2 0.2 0.2\nnewmtl tex\nKd 1 1 1\nmap_Kd tex.png\n"
    return {"tetra_mtl.obj": text.encode(), "tetra.mtl": mtl.encode(), "tex.png": png(color_image((4, 4)))}


@functools.cache
def _gltf() -> tuple[bytes, bytes]:
    positions = np.asarray(TETRA_V, np.float32)
    indices = np.asarray(TETRA_F, np.uint32).ravel()
    blob = positions.tobytes() + indices.tobytes()
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": [0.0, 0.0, 0.0]}],
        "meshes": [{"name": "tetra", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.5, 0.2, 1.0], "roughnessFactor": 0.5}}],
        "buffers": [{"byteLength": len(blob), "uri": "tetra.bin"}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": positions.nbytes},
            {"buffer": 0, "byteOffset": positions.nbytes, "byteLength": indices.nbytes},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 1]},
            {"bufferView": 1, "componentType": 5125, "count": 12, "type": "SCALAR"},
        ],
    }
    return json.dumps(doc).encode(), blob


def gltf_json() -> dict[str, bytes]:
    """tetra.gltf (JSON) and its external buffer tetra.bin."""
    text, blob = _gltf()
    return {"tetra.gltf": text, "tetra.bin": blob}


def _matrix_text(m: np.ndarray) -> bytes:
    return ("\n".join(" ".join(f"{v:.9f}" for v in row) for row in m) + "\n").encode()


@functools.cache
def _layout_images(size) -> tuple[bytes, bytes]:
    depth_mm = np.round(depth_image(size).astype(np.float64) / DEPTH_SCALE * 1000).astype(np.uint16)
    return png(color_image(size)), png(depth_mm)


def open3d_folder(size=SIZES[0]) -> dict[str, bytes]:
    """Open3D's RGB-D layout: color/, depth/ (mm), camera_intrinsic.json, trajectory.log."""
    w, h = size
    color, depth = _layout_images(size)
    intrinsic = {"width": w, "height": h, "intrinsic_matrix": [w, 0, 0, 0, w, 0, (w - 1) / 2, (h - 1) / 2, 1]}
    log = b"0 0 1\n" + _matrix_text(np.eye(4))
    return {
        "color/000000.png": color,
        "depth/000000.png": depth,
        "camera_intrinsic.json": json.dumps(intrinsic).encode(),
        "trajectory.log": log,
    }


def scannet_folder(size=SIZES[0]) -> dict[str, bytes]:
    """ScanNet's export: color/0.jpg, depth/0.png (mm), intrinsic/*.txt (4 x 4), pose/0.txt."""
    w, h = size
    _, depth = _layout_images(size)
    k = np.eye(4)
    k[0, 0], k[1, 1], k[0, 2], k[1, 2] = w, w, (w - 1) / 2, (h - 1) / 2
    return {
        "color/0.jpg": png(color_image(size), ".jpg"),
        "depth/0.png": depth,
        "intrinsic/intrinsic_color.txt": _matrix_text(k),
        "intrinsic/intrinsic_depth.txt": _matrix_text(k),
        "intrinsic/extrinsic_color.txt": _matrix_text(np.eye(4)),
        "intrinsic/extrinsic_depth.txt": _matrix_text(np.eye(4)),
        "pose/0.txt": _matrix_text(np.eye(4)),
    }
