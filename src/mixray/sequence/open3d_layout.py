"""Open3D's RGB-D layout (its reconstruction system and RealSense recorder):

* ``color/`` and ``depth/``: as many images, paired in name order (``000000.jpg`` /
  ``000000.png``); depth 16-bit PNG in millimetres (``depth_scale`` 1000 units per metre,
  overridable in ``[sequence]``), registered to the colour camera, same size;
* ``camera_intrinsic.json``: a ``PinholeCameraIntrinsic``: ``width``, ``height`` (pixels)
  and ``intrinsic_matrix``, 3 x 3 stored column-major ``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``;
* ``trajectory.log``: per frame a line ``i j k`` (ids) and the 4 x 4 camera-to-world matrix
  (metres) in 4 lines, frames in image order (Open3D's ``PinholeCameraTrajectory``).

Open3D's camera axes are OpenCV's (x right, y down, z forward), so poses are used as they
are, in the trajectory's world frame. Frame timestamps are the frame indices.
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..errors import InputError
from ..render.camera import Intrinsics
from .loaders import ImagePairSource, load_folder_sequence
from .record3d import MAX_SIDE

DEPTH_SCALE = 1000.0  # Open3D depth PNG units per metre (millimetres)


def read_intrinsic_json(path: str) -> tuple[Intrinsics, tuple[int, int]]:
    """(intrinsics, (width, height)) of a ``PinholeCameraIntrinsic`` JSON file."""
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, None, f"cannot read JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise InputError(path, None, "expected a JSON object")
    size = []
    for key in ("width", "height"):
        v = doc.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_SIDE:
            raise InputError(path, key, f"expected an integer in [1, {MAX_SIDE}], got {v!r}")
        size.append(v)
    m = doc.get("intrinsic_matrix")
    if not (
        isinstance(m, list) and len(m) == 9 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in m)
    ):
        raise InputError(path, "intrinsic_matrix", f"expected 9 numbers (column-major 3 x 3), got {str(m)[:80]}")
    k = np.asarray(m, np.float64).reshape(3, 3).T
    if not np.all(np.isfinite(k)) or not np.allclose(k[2], [0, 0, 1]):
        raise InputError(path, "intrinsic_matrix", f"not a finite pinhole matrix: {k.tolist()}")
    intr = Intrinsics(*(float(v) for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2])))
    intr.validate(path, "intrinsic_matrix")
    return intr, (size[0], size[1])


def read_trajectory_log(path: str) -> list[np.ndarray]:
    """The camera-to-world 4 x 4 matrices of a ``trajectory.log``, in file order."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = [(n, line.split()) for n, line in enumerate(fh, 1) if line.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read: {exc}") from exc
    if not lines or len(lines) % 5:
        raise InputError(path, None, f"expected blocks of 5 lines (ids, then 4 matrix rows), got {len(lines)} lines")
    poses = []
    for b in range(0, len(lines), 5):
        number = lines[b][0]
        rows = [f for _, f in lines[b + 1 : b + 5]]
        if len(lines[b][1]) != 3 or any(len(r) != 4 for r in rows):
            raise InputError(path, f"line {number}", "expected 'i j k' and then 4 rows of 4 numbers")
        try:
            m = np.array([[float(x) for x in r] for r in rows])
        except ValueError as exc:
            raise InputError(path, f"line {number}", f"non-numeric matrix entry: {exc}") from exc
        r = m[:3, :3]
        if (
            not np.all(np.isfinite(m))
            or not np.allclose(m[3], [0, 0, 0, 1])
            or not np.allclose(r @ r.T, np.eye(3), atol=1e-4)
        ):
            raise InputError(path, f"line {number}", "not a finite rigid transform (rotation, translation, 0 0 0 1)")
        poses.append(m)
    return poses


def open3d_source(folder: str, depth_scale: float | None) -> ImagePairSource:
    """The frames of an Open3D RGB-D folder."""
    intrinsic_file = os.path.join(folder, "camera_intrinsic.json")
    intrinsics, size = read_intrinsic_json(intrinsic_file)
    frames = load_folder_sequence(folder)
    log = os.path.join(folder, "trajectory.log")
    poses = read_trajectory_log(log)
    if len(poses) != len(frames):
        raise InputError(log, None, f"{len(poses)} poses for {len(frames)} colour images")
    for frame, pose in zip(frames, poses):
        frame.cam_to_world = pose
    return ImagePairSource(frames, intrinsics, depth_scale or DEPTH_SCALE, None, size, intrinsic_file)
