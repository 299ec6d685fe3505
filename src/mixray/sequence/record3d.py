"""Record3D's ``.r3d`` capture (iPhone / iPad LiDAR, ARKit), a zip archive of:

* ``metadata``: JSON with ``w``, ``h`` (colour size, pixels), ``dw``, ``dh`` (depth size),
  ``K`` (colour intrinsics, 3 x 3 stored column-major: ``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``),
  ``poses`` (per frame ``[qx, qy, qz, qw, tx, ty, tz]``, camera-to-world, metres) and
  ``frameTimestamps`` (seconds) or ``fps``;
* ``rgbd/N.jpg``: colour frame N (sRGB JPEG, h x w);
* ``rgbd/N.depth``: its depth, LZFSE-compressed float32 metres, row-major dh x dw, z-depth,
  covering the colour image's field of view; non-finite or <= 0 values are no data;
* ``rgbd/N.conf`` (optional): LZFSE-compressed uint8 ARKit confidence, 0 low, 1 medium,
  2 high; depth below ``MIN_CONFIDENCE`` is dropped.

ARKit's camera axes are x right, y up, z backwards; the loader turns them into mixray's
(x right, y down, z forward): cam_to_world_cv = cam_to_world_arkit @ diag(1, -1, -1, 1).
The world frame stays ARKit's (gravity along -y, metres): set ``[envmap] up = [0, 1, 0]``.
Depth (256 x 192 on iPhones) is upsampled to the colour image, once that is fitted to
``max_pixels``, by joint bilateral upsampling guided by the colour (``render.resample``).
"""

from __future__ import annotations

import json
import math
import zipfile

import numpy as np

from ..errors import InputError
from ..io.images import srgb_to_linear
from ..render.camera import Intrinsics, pose_to_matrix
from ..render.capture import Capture
from ..render.resample import fitted_size, joint_bilateral_upsample, resize_color, scale_intrinsics
from .loaders import SequenceFrame

MAX_SIDE = 8192  # largest declared image side accepted (pixels), checked before allocating
MAX_JPEG_BYTES = 64 << 20
MIN_CONFIDENCE = 1  # ARKit confidence kept: medium and high
ARKIT_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # camera axes: (right, up, back) -> (right, down, forward)


def _numbers(file, field, value, length=None) -> np.ndarray:
    if (
        not isinstance(value, list)
        or (length is not None and len(value) != length)
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
    ):
        raise InputError(file, field, f"expected a list of {length or 'some'} numbers, got {str(value)[:80]}")
    a = np.asarray(value, np.float64)
    if not np.all(np.isfinite(a)):
        raise InputError(file, field, "values must be finite")
    return a


def _side(file, meta, key) -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_SIDE:
        raise InputError(file, f"metadata.{key}", f"expected an integer in [1, {MAX_SIDE}], got {v!r}")
    return v


class Record3DSource:
    """The frames of a ``.r3d`` file (a ``layouts.FrameSource``); metadata validated on open."""

    def __init__(self, path: str):
        self.path = path
        try:
            self.zip = zipfile.ZipFile(path)
        except (OSError, zipfile.BadZipFile) as exc:
            raise InputError(path, None, f"not a readable .r3d (zip) file: {exc}") from exc
        try:
            meta = json.loads(self._member("metadata", 1 << 26))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(path, "metadata", f"not JSON: {exc}") from exc
        if not isinstance(meta, dict):
            raise InputError(path, "metadata", "expected a JSON object")
        self.size = _side(path, meta, "w"), _side(path, meta, "h")
        self.depth_size = _side(path, meta, "dw"), _side(path, meta, "dh")
        k = _numbers(path, "metadata.K", meta.get("K"), 9).reshape(3, 3).T  # stored column-major
        if not (k[0, 0] > 0 and k[1, 1] > 0 and np.allclose(k[2], [0, 0, 1]) and k[1, 0] == 0 and k[0, 1] == 0):
            raise InputError(path, "metadata.K", f"not a pinhole matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]: {k.tolist()}")
        self.intrinsics = Intrinsics(*(float(v) for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2])))
        poses = meta.get("poses")
        if not isinstance(poses, list) or not poses:
            raise InputError(path, "metadata.poses", "expected a non-empty list of [qx, qy, qz, qw, tx, ty, tz]")
        times = self._timestamps(meta, len(poses))
        self.frames = []
        for i, p in enumerate(poses):
            q = _numbers(path, f"metadata.poses[{i}]", p, 7)
            try:
                arkit = pose_to_matrix([*q[4:], *q[:4]])
            except ValueError as exc:
                raise InputError(path, f"metadata.poses[{i}]", str(exc)) from exc
            for ext in ("jpg", "depth"):
                if f"rgbd/{i}.{ext}" not in self.zip.NameToInfo:
                    raise InputError(path, f"rgbd/{i}.{ext}", "missing member (metadata lists this frame)")
            self.frames.append(
                SequenceFrame(times[i], f"{path}:rgbd/{i}.jpg", f"{path}:rgbd/{i}.depth", times[i], arkit @ ARKIT_TO_CV)
            )

    def _timestamps(self, meta, n) -> list[float]:
        if "frameTimestamps" in meta:
            return _numbers(self.path, "metadata.frameTimestamps", meta["frameTimestamps"], n).tolist()
        fps = meta.get("fps", 1.0)
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
            raise InputError(self.path, "metadata.fps", f"expected a positive number, got {fps!r}")
        return [i / fps for i in range(n)]

    def _member(self, name: str, max_bytes: int) -> bytes:
        info = self.zip.NameToInfo.get(name)
        if info is None:
            raise InputError(self.path, name, "missing member")
        if info.file_size > max_bytes:
            raise InputError(self.path, name, f"declares {info.file_size} bytes, more than {max_bytes}")
        try:
            return self.zip.read(info)
        except (OSError, zipfile.BadZipFile, EOFError, NotImplementedError, RuntimeError) as exc:
            raise InputError(self.path, name, f"cannot read: {exc}") from exc

    def _plane(self, name: str, dtype) -> np.ndarray:
        """An LZFSE member decompressed to a dh x dw array of ``dtype``."""
        import lzfse

        dw, dh = self.depth_size
        expected = dw * dh * np.dtype(dtype).itemsize
        try:
            raw = lzfse.decompress(self._member(name, expected + (1 << 20)))
        except (lzfse.error, MemoryError) as exc:  # MemoryError: a corrupt stream declaring a huge size
            raise InputError(self.path, name, f"not LZFSE data: {exc}") from exc
        if len(raw) != expected:
            raise InputError(self.path, name, f"decompresses to {len(raw)} bytes, expected {dw}x{dh}: {expected}")
        return np.frombuffer(raw, dtype).reshape(dh, dw)

    def capture(self, k: int, max_pixels: int | None) -> Capture:
        """Frame ``k``: colour fitted to ``max_pixels``, depth upsampled to it (joint bilateral)."""
        import imageio.v3 as iio

        name = f"rgbd/{k}.jpg"
        try:
            img = np.asarray(iio.imread(self._member(name, MAX_JPEG_BYTES)))
        except InputError:
            raise
        except Exception as exc:
            raise InputError(self.path, name, f"cannot decode: {exc}") from exc
        w, h = self.size
        if img.dtype != np.uint8 or img.shape[:2] != (h, w) or img.ndim != 3 or img.shape[2] < 3:
            raise InputError(self.path, name, f"expected an 8-bit RGB {w}x{h} image (metadata.w, h), got {img.shape}")
        width, height = fitted_size(w, h, max_pixels)
        color = resize_color(srgb_to_linear(img[..., :3].astype(np.float32) / 255.0), width, height)
        depth = np.array(self._plane(f"rgbd/{k}.depth", "<f4"), np.float32)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        if f"rgbd/{k}.conf" in self.zip.NameToInfo:
            depth[self._plane(f"rgbd/{k}.conf", np.uint8) < MIN_CONFIDENCE] = 0.0
        capture = Capture(
            color=color,
            depth_m=joint_bilateral_upsample(depth, color),
            intrinsics=scale_intrinsics(self.intrinsics, width / w, height / h),
            cam_to_world=self.frames[k].cam_to_world,
            color_path=self.frames[k].color_path,
            depth_path=self.frames[k].depth_path,
        )
        capture.validate(self.path)
        return capture
