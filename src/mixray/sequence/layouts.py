"""Capture layouts a ``[sequence] path`` may name, and the frame source each is read into.

A frame source lists its frames (``frames``: timestamp, the files, the camera-to-world pose
in the OpenCV camera convention, in the layout's own world frame) and loads frame ``k`` as a
``Capture``: pinhole (distortion undone), colour and depth registered at one size, at most
``max_pixels`` pixels. Layouts (docs/captures.md):

* ``"tum"``: TUM RGB-D (``associations.txt`` or ``rgb.txt`` + ``depth.txt``), ``loaders``;
* ``"folder"``: ``color/`` + ``depth/`` (+ ``poses.txt``, ``camera.txt``), ``loaders``;
* ``"record3d"``: a Record3D ``.r3d`` file (iPhone LiDAR), ``record3d``;
* ``"open3d"``: ``color/``, ``depth/``, ``camera_intrinsic.json``, ``trajectory.log``, ``open3d_layout``;
* ``"scannet"``: ScanNet's export, ``color/``, ``depth/``, ``intrinsic/``, ``pose/``, ``scannet``.
"""

from __future__ import annotations

import os
from typing import Protocol

from ..render.capture import Capture
from .loaders import SequenceFrame

LAYOUTS = ("tum", "folder", "record3d", "open3d", "scannet")


class FrameSource(Protocol):
    frames: list[SequenceFrame]  # every frame of the layout, in order

    def capture(self, k: int, max_pixels: int | None) -> Capture:
        """Frame ``k`` as a validated Capture of at most ``max_pixels`` pixels (None: native)."""
        ...


def detect_layout(path: str) -> str:
    """The layout of ``path``: a ``.r3d`` file is Record3D; a folder with
    ``camera_intrinsic.json`` and ``trajectory.log`` Open3D; one with ``intrinsic/`` and
    ``pose/`` ScanNet; one with ``associations.txt`` or ``rgb.txt`` TUM; else a plain folder."""
    if os.path.isfile(path) and path.lower().endswith(".r3d"):
        return "record3d"
    has = lambda name: os.path.exists(os.path.join(path, name))  # noqa: E731
    if has("camera_intrinsic.json") and has("trajectory.log"):
        return "open3d"
    if os.path.isdir(os.path.join(path, "intrinsic")) and os.path.isdir(os.path.join(path, "pose")):
        return "scannet"
    if has("associations.txt") or has("rgb.txt"):
        return "tum"
    return "folder"


def open_layout(layout: str, path: str, depth_scale: float | None) -> FrameSource:
    """The frame source of a Record3D, Open3D or ScanNet capture at ``path`` (``depth_scale``:
    depth PNG units per metre, None for the layout's own)."""
    if layout == "record3d":
        from .record3d import Record3DSource

        return Record3DSource(path)
    if layout == "open3d":
        from .open3d_layout import open3d_source

        return open3d_source(path, depth_scale)
    from .scannet import ScanNetSource

    return ScanNetSource(path, depth_scale)
