"""Small valid input files, written by the fuzz suite before it mutates them, and the TOML
writer for scene documents (tomllib only reads)."""

from __future__ import annotations

import functools
import io
import json
import math
import os

import numpy as np

SIZES = ((16, 12), (24, 16))  # (width, height): the render cases' image sizes (kernels compiled once each)
DEPTH_SCALE = 5000.0
PLANE_DEPTH_M = 1.5  # the real surface: a fronto-parallel plane


def png(arr: np.ndarray, ext: str = ".png") -> bytes:
    import imageio.v3 as iio

    return iio.imwrite("<bytes>", arr, extension=ext)


def exr(channels: dict[str, np.ndarray]) -> bytes:
    """An EXR file's bytes (write_exr writes to paths only)."""
    import tempfile

    from mixray.io.images import write_exr

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "x.exr")
        write_exr(path, channels)
        with open(path, "rb") as fh:
            return fh.read()


def hdr(radiance: np.ndarray) -> bytes:
    """A Radiance HDR file's bytes (Mitsuba's writer)."""
    import tempfile

    import mitsuba as mi

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "x.hdr")
        mi.Bitmap(np.ascontiguousarray(radiance, np.float32)).write(path)
        with open(path, "rb") as fh:
            return fh.read()


def color_image(size, seed: int = 0) -> np.ndarray:
    w, h = size
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def depth_image(size, depth_m: float = PLANE_DEPTH_M) -> np.ndarray:
    w, h = size
    return np.full((h, w), round(depth_m * DEPTH_SCALE), np.uint16)


def environment_image(seed: int = 0) -> np.ndarray:
    """8 x 16 lat-long radiance, positive, with a brighter texel."""
    rad = np.random.default_rng(seed).uniform(0.1, 1.0, (8, 16, 3)).astype(np.float32)
    rad[1, 3] = 20.0
    return rad


def ply(vertices, faces, binary: bool = False) -> bytes:
    header = (
        f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex {len(vertices)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    if binary:
        body = np.asarray(vertices, "<f4").tobytes() + b"".join(
            bytes([3]) + np.asarray(f, "<i4").tobytes() for f in faces
        )
    else:
        body = (
            "".join(f"{x} {y} {z}\n" for x, y, z in vertices) + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces)
        ).encode()
    return header + body


def obj(vertices, faces) -> bytes:
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return ("\n".join(lines) + "\n").encode()


TETRA_V = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]
TETRA_F = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
ZERO_AREA_F = [(0, 1, 1), (0, 2, 1), (2, 2, 2)]  # two degenerate triangles beside a real one
NAN_V = [(0.0, 0.0, 0.0), (float("nan"), 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]


@functools.cache
def _base_files(size) -> dict[str, bytes]:
    """The valid inputs of the base scene (name -> bytes) and its variants' files."""
    w, h = size
    return {
        "rgb.png": png(color_image(size)),
        "rgb.jpg": png(color_image(size), ".jpg"),
        "rgb.exr": exr({"": color_image(size).astype(np.float32) / 255}),
        "depth.png": png(depth_image(size)),
        "depth.exr": exr({"Z": depth_image(size).astype(np.float32) / DEPTH_SCALE}),
        "depth_small.png": png(depth_image((w // 2, h // 2))),  # another size than colour
        "depth_zero.png": png(np.zeros((h, w), np.uint16)),  # no valid pixel
        "env.hdr": hdr(environment_image()),
        "env.exr": exr({"": environment_image()}),
        "env_ldr.png": png((np.clip(environment_image(), 0, 1) * 255).astype(np.uint8)),
        "env_black.hdr": hdr(np.zeros((8, 16, 3), np.float32)),  # all-black environment
        "tetra.ply": ply(TETRA_V, TETRA_F),
        "tetra_bin.ply": ply(TETRA_V, TETRA_F, binary=True),
        "tetra.obj": obj(TETRA_V, TETRA_F),
        "zero_area.ply": ply(TETRA_V, ZERO_AREA_F),
        "zero_area.obj": obj(TETRA_V, ZERO_AREA_F),
        "nan.ply": ply(NAN_V, TETRA_F, binary=True),
        "tetra.glb": glb(TETRA_V, TETRA_F),
    }


def glb(vertices, faces) -> bytes:
    """A binary glTF of one primitive (trimesh's exporter)."""
    import trimesh

    return trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False).export(file_type="glb")


@functools.cache
def _record3d(size=(32, 24), depth_size=(16, 12)) -> dict[str, bytes]:
    """The members of a small .r3d (tests/sequence/layout_fixtures.write_record3d's layout),
    made once."""
    import tempfile
    import zipfile

    from ..sequence.layout_fixtures import camera_pose, write_record3d

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "scan.r3d")
        write_record3d(path, camera_pose(), size=size, depth_size=depth_size)
        with zipfile.ZipFile(path) as z:
            return {n: z.read(n) for n in z.namelist()}


def record3d() -> dict[str, bytes]:
    return dict(_record3d())


def zipped(members: dict[str, bytes]) -> bytes:
    import zipfile

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buffer.getvalue()


def base_files(size=SIZES[0]) -> dict[str, bytes]:
    """A fresh copy of the valid inputs (name -> bytes), made once per size."""
    return dict(_base_files(tuple(size)))


def base_scene(size=SIZES[0]) -> dict:
    """A scene document naming base_files(): a tetrahedron 1 m in front of a plane at 1.5 m."""
    w, h = size
    return {
        "capture": {
            "color": "rgb.png",
            "depth": "depth.png",
            "depth_scale": DEPTH_SCALE,
            "intrinsics": [float(w), float(w), (w - 1) / 2, (h - 1) / 2],
        },
        "envmap": {"path": "env.hdr", "rotation": [0.0, 30.0, 0.0], "scale": 1.0},
        "object": [
            {
                "mesh": "tetra.ply",
                "translate": [-0.1, -0.1, 1.0],
                "rotate": [10.0, 20.0, 0.0],
                "scale": 0.2,
                "material": {"type": "diffuse", "albedo": [0.6, 0.5, 0.4]},
            }
        ],
        "render": {"aa": 1, "secondary": 1, "seed": 0},
    }


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_document(doc: dict) -> str:
    """TOML text of a scene document: top-level tables, arrays of tables, inline values below."""
    out = io.StringIO()
    for key, value in doc.items():
        name = json.dumps(key, ensure_ascii=False)
        if isinstance(value, dict):
            out.write(
                f"[{name}]\n"
                + "".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_value(v)}\n" for k, v in value.items())
            )
        elif isinstance(value, list) and value and all(isinstance(t, dict) for t in value):
            for t in value:
                out.write(
                    f"[[{name}]]\n"
                    + "".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_value(v)}\n" for k, v in t.items())
                )
        else:
            out.write(f"{name} = {toml_value(value)}\n")
    return out.getvalue()


def tum_folder(size=SIZES[0], frames: int = 3) -> dict[str, bytes]:
    """A TUM RGB-D layout (rgb.txt, depth.txt, groundtruth.txt, camera.txt and the images):
    ``frames`` frames at 30 Hz, depth 5 ms after colour, poses at 100 Hz."""
    files = base_files(size)
    rgb, depth, gt = ["# colour"], ["# depth"], ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(frames):
        t = 1.0 + k / 30
        rgb.append(f"{t:.6f} rgb/{k}.png")
        depth.append(f"{t + 0.005:.6f} depth/{k}.png")
        out = {f"rgb/{k}.png": files["rgb.png"], f"depth/{k}.png": files["depth.png"]}
        files.update(out)
    for k in range(int(frames / 30 * 100) + 20):
        gt.append(f"{0.95 + k / 100:.6f} {0.01 * k:.4f} 0 0 0 0 0 1")
    w, h = size
    camera = [f"fx {w}", f"fy {w}", f"cx {(w - 1) / 2}", f"cy {(h - 1) / 2}", f"depth_scale {DEPTH_SCALE}"]
    for name, lines in (("rgb.txt", rgb), ("depth.txt", depth), ("groundtruth.txt", gt), ("camera.txt", camera)):
        files[name] = ("\n".join(lines) + "\n").encode()
    files["associations.txt"] = (
        "\n".join(f"{r.split()[0]} {r.split()[1]} {d.split()[0]} {d.split()[1]}" for r, d in zip(rgb[1:], depth[1:]))
        + "\n"
    ).encode()
    return files
