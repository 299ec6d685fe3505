"""ScanNet's exported layout (``SensReader``'s ``reader.py`` output):

* ``color/N.jpg``: colour frame N (sRGB, 1296 x 968 in ScanNet);
* ``depth/N.png``: its depth, 16-bit PNG in millimetres (``depth_scale`` 1000, overridable),
  from the depth camera (640 x 480), not registered to the colour image;
* ``intrinsic/intrinsic_color.txt``, ``intrinsic_depth.txt``: 4 x 4 text, the pinhole
  matrix in the top-left 3 x 3 (fx, fy, cx, cy in pixels);
* ``intrinsic/extrinsic_color.txt``, ``extrinsic_depth.txt``: 4 x 4 text, each camera's
  frame to the rig's base frame (SensorData's ``m_extrinsic``; colour is usually identity);
* ``pose/N.txt``: 4 x 4 text, the base frame's camera-to-world (metres); ScanNet writes
  ``-inf`` where tracking failed: such a frame has no pose.

Camera axes are OpenCV's (x right, y down, z forward). Colour camera-to-world is
``pose @ extrinsic_color``. Depth is registered into the colour camera after the colour is
fitted to ``max_pixels``: each depth pixel is back-projected with the depth intrinsics,
moved by ``inv(extrinsic_color) @ extrinsic_depth`` and splatted, z-buffered, into the
colour camera (``render.resample.register_depth``). Timestamps are N / 30 s (30 Hz).
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from ..render.camera import Intrinsics
from ..render.capture import Capture, load_color, load_depth
from ..render.resample import fitted_size, register_depth, resize_color, scale_intrinsics
from .loaders import SequenceFrame

DEPTH_SCALE = 1000.0  # ScanNet depth PNG units per metre (millimetres)
FPS = 30.0


def read_matrix(path: str, allow_inf: bool = False) -> np.ndarray | None:
    """A 4 x 4 text matrix; None where ``allow_inf`` and it holds non-finite entries."""
    if not os.path.isfile(path):
        raise InputError(path, None, "file not found")
    try:
        m = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise InputError(path, None, f"expected a 4 x 4 matrix of numbers: {exc}") from exc
    if m.shape != (4, 4):
        raise InputError(path, None, f"expected a 4 x 4 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        if allow_inf:
            return None
        raise InputError(path, None, "non-finite entries")
    return m


def _rigid(path: str, m: np.ndarray) -> np.ndarray:
    r = m[:3, :3]
    if not np.allclose(m[3], [0, 0, 0, 1]) or not np.allclose(r @ r.T, np.eye(3), atol=1e-4):
        raise InputError(path, None, "not a rigid transform (rotation, translation, 0 0 0 1)")
    return m


def _intrinsics(path: str) -> Intrinsics:
    m = read_matrix(path)
    intr = Intrinsics(*(float(v) for v in (m[0, 0], m[1, 1], m[0, 2], m[1, 2])))
    intr.validate(path, "fx, fy")
    return intr


def _numbered(folder: str, suffix: str) -> dict[int, str]:
    if not os.path.isdir(folder):
        raise InputError(folder, None, "folder not found (ScanNet's export has color/, depth/, pose/, intrinsic/)")
    out = {}
    for name in os.listdir(folder):
        stem, ext = os.path.splitext(name)
        if ext.lower() == suffix and stem.isdigit():
            out[int(stem)] = os.path.join(folder, name)
    return out


class ScanNetSource:
    """The frames of a ScanNet export folder (a ``layouts.FrameSource``)."""

    def __init__(self, folder: str, depth_scale: float | None = None):
        intr_dir = os.path.join(folder, "intrinsic")
        self.color_intrinsics = _intrinsics(os.path.join(intr_dir, "intrinsic_color.txt"))
        self.depth_intrinsics = _intrinsics(os.path.join(intr_dir, "intrinsic_depth.txt"))
        self.extrinsic_color = _rigid(p := os.path.join(intr_dir, "extrinsic_color.txt"), read_matrix(p))
        extrinsic_depth = _rigid(p := os.path.join(intr_dir, "extrinsic_depth.txt"), read_matrix(p))
        self.depth_to_color = np.linalg.inv(self.extrinsic_color) @ extrinsic_depth
        self.depth_scale = depth_scale or DEPTH_SCALE
        colors = _numbered(os.path.join(folder, "color"), ".jpg")
        depths = _numbered(os.path.join(folder, "depth"), ".png")
        poses = _numbered(os.path.join(folder, "pose"), ".txt")
        if not colors:
            raise InputError(os.path.join(folder, "color"), None, "no N.jpg images")
        self.frames = []
        for n in sorted(colors):
            for files, what in ((depths, "depth/N.png"), (poses, "pose/N.txt")):
                if n not in files:
                    raise InputError(colors[n], None, f"colour frame {n} has no {what.replace('N', str(n))}")
            pose = read_matrix(poses[n], allow_inf=True)
            cam_to_world = None if pose is None else _rigid(poses[n], pose) @ self.extrinsic_color
            self.frames.append(SequenceFrame(n / FPS, colors[n], depths[n], n / FPS, cam_to_world))

    def capture(self, k: int, max_pixels: int | None) -> Capture:
        """Frame ``k``: colour fitted to ``max_pixels``, depth registered into it."""
        f = self.frames[k]
        color = load_color(f.color_path)
        h, w = color.shape[:2]
        width, height = fitted_size(w, h, max_pixels)
        intr = scale_intrinsics(self.color_intrinsics, width / w, height / h)
        depth = load_depth(f.depth_path, self.depth_scale)
        if not np.all(np.isfinite(depth)) or depth.min() < 0:
            raise InputError(f.depth_path, "capture.depth", "depth has NaN/Inf or negative values")
        capture = Capture(
            color=resize_color(color, width, height),
            depth_m=register_depth(depth, self.depth_intrinsics, self.depth_to_color, intr, (width, height)),
            intrinsics=intr,
            cam_to_world=np.eye(4) if f.cam_to_world is None else f.cam_to_world,
            color_path=f.color_path,
            depth_path=f.depth_path,
        )
        capture.validate(f.depth_path)
        return capture
