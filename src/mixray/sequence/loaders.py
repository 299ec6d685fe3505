"""Capture stage, sequences: RGB-D frames in the TUM RGB-D layout.

* ``rgb.txt`` / ``depth.txt``: ``timestamp filename`` per line (``#`` comments), associated
  one-to-one by nearest timestamp within a tolerance, smallest differences first (as TUM's
  ``associate.py``); or a ready associations file ``rgb_ts rgb_file depth_ts depth_file``.
* ``groundtruth.txt``: ``timestamp tx ty tz qx qy qz qw``, the colour camera's optical
  centre in the motion-capture world, camera-to-world; interpolated to the colour
  timestamps (linear in translation, spherical-linear in rotation).
Timestamps are seconds. Every error names the file and the line.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..render.camera import Intrinsics, pose_to_matrix
from ..render.capture import Capture, load_color, load_depth
from ..render.lens import undistort, validate_distortion
from ..render.resample import fit_capture

# TUM RGB-D published pinhole calibrations.
TUM_INTRINSICS = {
    "freiburg1": Intrinsics(517.3, 516.5, 318.6, 255.3),
    "freiburg2": Intrinsics(520.9, 521.0, 325.1, 249.7),
    "freiburg3": Intrinsics(535.4, 539.2, 320.1, 247.6),
}
# Their OpenCV distortion (k1, k2, p1, p2, k3): fr1 / fr2 images are stored distorted (TUM's
# calibration page, ORB-SLAM2 TUM1.yaml / TUM2.yaml); fr3's were undistorted before release.
TUM_DISTORTION = {
    "freiburg1": (0.262383, -0.953104, -0.005358, 0.002628, 1.163314),
    "freiburg2": (0.231222, -0.784899, -0.003257, -0.000105, 0.917205),
    "freiburg3": (0.0, 0.0, 0.0, 0.0, 0.0),
}
TUM_DEPTH_SCALE = 5000.0  # depth PNG units per metre


@dataclass
class SequenceFrame:
    timestamp: float  # colour image time, seconds
    color_path: str
    depth_path: str
    depth_timestamp: float
    cam_to_world: np.ndarray | None = None  # 4 x 4, metres


def _rows(path: str, columns: int) -> list[tuple[int, list[str]]]:
    """(line number, fields) of the data lines, each with at least ``columns`` fields."""
    if not os.path.isfile(path):
        raise InputError(path, None, "file not found")
    rows = []
    with open(path, "rb") as fh:
        for number, raw in enumerate(fh, 1):
            try:
                line = raw.decode("utf-8").strip()
            except UnicodeDecodeError as exc:
                raise InputError(path, f"line {number}", f"not UTF-8 text (byte {exc.start} of the line)") from exc
            if not line or line.startswith("#"):
                continue
            fields = line.replace(",", " ").split()
            if len(fields) < columns:
                raise InputError(path, f"line {number}", f"expected {columns} fields, got {len(fields)}")
            rows.append((number, fields))
    if not rows:
        raise InputError(path, None, "no data lines")
    return rows


def _stamp(path: str, number: int, text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise InputError(path, f"line {number}", f"bad timestamp {text!r}") from exc
    if not np.isfinite(value):
        raise InputError(path, f"line {number}", f"bad timestamp {text!r}")
    return value


def read_file_list(path: str) -> list[tuple[float, str]]:
    """``timestamp filename`` lines (rgb.txt, depth.txt); filenames relative to the file."""
    folder = os.path.dirname(path)
    return [(_stamp(path, n, f[0]), os.path.join(folder, f[1])) for n, f in _rows(path, 2)]


def associate(first: list[float], second: list[float], max_difference: float = 0.02) -> list[tuple[int, int]]:
    """One-to-one index pairs of nearest timestamps within ``max_difference`` seconds,
    closest pairs first, returned in the order of ``first``."""
    a, b = np.asarray(first, float), np.asarray(second, float)
    diff = np.abs(a[:, None] - b[None, :])
    candidates = np.argwhere(diff <= max_difference)
    order = np.argsort(diff[candidates[:, 0], candidates[:, 1]], kind="stable")
    used_a, used_b, pairs = set(), set(), []
    for i, j in candidates[order]:
        if i not in used_a and j not in used_b:
            used_a.add(int(i))
            used_b.add(int(j))
            pairs.append((int(i), int(j)))
    return sorted(pairs)


def read_associations(path: str) -> list[SequenceFrame]:
    """A ready associations file: ``rgb_ts rgb_file depth_ts depth_file`` per line."""
    folder = os.path.dirname(path)
    return [
        SequenceFrame(
            _stamp(path, n, f[0]), os.path.join(folder, f[1]), os.path.join(folder, f[3]), _stamp(path, n, f[2])
        )
        for n, f in _rows(path, 4)
    ]


@dataclass
class Trajectory:
    times: np.ndarray  # N, seconds, increasing
    translations: np.ndarray  # N x 3, metres
    quaternions: np.ndarray  # N x 4, qx qy qz qw
    path: str | None = None

    def pose(self, t: float, max_gap: float = 0.05) -> np.ndarray:
        """Camera-to-world 4 x 4 at time ``t``: lerp / slerp between the bracketing rows,
        which must lie within ``max_gap`` seconds of ``t`` (mocap runs at 100 Hz)."""
        from scipy.spatial.transform import Rotation, Slerp

        i = int(np.searchsorted(self.times, t))
        if i == 0 or i == len(self.times):
            if i == 0 and np.isclose(t, self.times[0]):
                i = 1
            else:
                raise InputError(
                    self.path,
                    "timestamp",
                    f"{t:.6f} s lies outside the trajectory ({self.times[0]:.6f} .. {self.times[-1]:.6f} s)",
                )
        t0, t1 = self.times[i - 1], self.times[i]
        if min(t - t0, t1 - t) > max_gap:
            raise InputError(self.path, "timestamp", f"no pose within {max_gap} s of {t:.6f} s")
        w = (t - t0) / (t1 - t0)
        rot = Slerp([t0, t1], Rotation.from_quat(self.quaternions[i - 1 : i + 1]))([t])[0]
        m = np.eye(4)
        m[:3, :3] = rot.as_matrix()
        m[:3, 3] = (1 - w) * self.translations[i - 1] + w * self.translations[i]
        return m


def read_trajectory(path: str) -> Trajectory:
    """``groundtruth.txt``: ``timestamp tx ty tz qx qy qz qw`` per line."""
    rows = _rows(path, 8)
    try:
        data = np.array([[float(x) for x in f[:8]] for _, f in rows])
    except ValueError as exc:
        raise InputError(path, None, f"non-numeric field: {exc}") from exc
    if not np.all(np.isfinite(data)):
        raise InputError(path, None, "non-finite values")
    order = np.argsort(data[:, 0], kind="stable")
    data = data[order]
    norms = np.linalg.norm(data[:, 4:8], axis=1)
    if np.any(norms < 1e-6):
        bad = rows[int(order[np.argmin(norms)])][0]
        raise InputError(path, f"line {bad}", "zero quaternion")
    return Trajectory(data[:, 0], data[:, 1:4], data[:, 4:8] / norms[:, None], path)


def load_tum_sequence(folder: str, max_difference: float = 0.02) -> list[SequenceFrame]:
    """Frames of a TUM RGB-D folder (associations.txt, else rgb.txt + depth.txt), with their
    ground-truth poses when groundtruth.txt is present."""
    assoc = os.path.join(folder, "associations.txt")
    if os.path.isfile(assoc):
        frames = read_associations(assoc)
    else:
        rgb = read_file_list(os.path.join(folder, "rgb.txt"))
        depth = read_file_list(os.path.join(folder, "depth.txt"))
        frames = [
            SequenceFrame(rgb[i][0], rgb[i][1], depth[j][1], depth[j][0])
            for i, j in associate([r[0] for r in rgb], [d[0] for d in depth], max_difference)
        ]
        if not frames:
            raise InputError(
                os.path.join(folder, "depth.txt"), None, f"no depth frame within {max_difference} s of any colour frame"
            )
    gt = os.path.join(folder, "groundtruth.txt")
    if os.path.isfile(gt):
        trajectory = read_trajectory(gt)
        for f in frames:
            f.cam_to_world = trajectory.pose(f.timestamp)
    for f in frames:
        for p in (f.color_path, f.depth_path):
            if not os.path.isfile(p):
                raise InputError(p, None, "file not found (listed in the sequence)")
    return frames


def read_camera_file(path: str) -> tuple[Intrinsics, float | None]:
    """``camera.txt``: ``key value`` lines (``fx fy cx cy``, optional ``depth_scale``);
    other keys (width, height, dist) are read past. Returns (intrinsics, depth_scale)."""
    values = {}
    for number, f in _rows(path, 2):
        if f[0] in ("fx", "fy", "cx", "cy", "depth_scale"):
            try:
                values[f[0]] = float(f[1])
            except ValueError as exc:
                raise InputError(path, f"line {number}", f"{f[0]}: expected a number, got {f[1]!r}") from exc
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in values]
    if missing:
        raise InputError(path, missing[0], "missing")
    intr = Intrinsics(values["fx"], values["fy"], values["cx"], values["cy"])
    intr.validate(path)
    scale = values.get("depth_scale")
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise InputError(path, "depth_scale", f"must be a positive number, got {scale}")
    return intr, scale


def read_camera_distortion(path: str) -> tuple[float, ...] | None:
    """``camera.txt``'s ``dist k1 k2 p1 p2 k3`` line (OpenCV order), or None without one."""
    for number, f in _rows(path, 2):
        if f[0] == "dist":
            try:
                return validate_distortion([float(x) for x in f[1:]], path, f"line {number}")
            except ValueError as exc:
                raise InputError(path, f"line {number}", f"dist: expected 5 numbers, got {f[1:]}") from exc
    return None


@dataclass
class ImagePairSource:
    """Frames that are colour / depth image files sharing one registered camera (TUM, plain
    folders, Open3D): a ``layouts.FrameSource``."""

    frames: list[SequenceFrame]
    intrinsics: Intrinsics
    depth_scale: float  # depth image units per metre
    distortion: tuple[float, ...] | None = None  # OpenCV (k1, k2, p1, p2, k3), undone at load
    size: tuple[int, int] | None = None  # (width, height) the layout declares, checked at load
    declared_in: str | None = None  # the file declaring ``size``

    def capture(self, k: int, max_pixels: int | None) -> Capture:
        """Frame ``k``: loaded, validated, undistorted, then fitted to ``max_pixels``."""
        f = self.frames[k]
        capture = Capture(
            color=load_color(f.color_path),
            depth_m=load_depth(f.depth_path, self.depth_scale),
            intrinsics=self.intrinsics,
            cam_to_world=np.eye(4) if f.cam_to_world is None else f.cam_to_world,
            color_path=f.color_path,
            depth_path=f.depth_path,
        )
        capture.validate(f.depth_path)
        if self.size is not None and capture.shape[::-1] != tuple(self.size):
            raise InputError(
                f.color_path,
                "capture.color",
                f"is {capture.shape[1]}x{capture.shape[0]} but {self.declared_in} declares {self.size[0]}x{self.size[1]}",
            )
        return fit_capture(undistort(capture, self.distortion), max_pixels)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff")


def load_folder_sequence(folder: str) -> list[SequenceFrame]:
    """A plain folder: ``color/`` and ``depth/`` with as many images, paired in sorted name
    order, and optionally ``poses.txt`` (``tx ty tz qx qy qz qw`` camera-to-world per frame,
    in the same order; TUM's quaternion order). Frame timestamps are the frame indices."""
    lists = {}
    for sub in ("color", "depth"):
        d = os.path.join(folder, sub)
        if not os.path.isdir(d):
            raise InputError(d, None, "folder not found (a plain sequence has color/ and depth/)")
        lists[sub] = sorted(os.path.join(d, n) for n in os.listdir(d) if n.lower().endswith(IMAGE_SUFFIXES))
    if not lists["color"]:
        raise InputError(os.path.join(folder, "color"), None, "no images")
    if len(lists["color"]) != len(lists["depth"]):
        raise InputError(
            os.path.join(folder, "depth"),
            None,
            f"{len(lists['depth'])} depth images for {len(lists['color'])} colour images",
        )
    frames = [SequenceFrame(float(i), c, d, float(i)) for i, (c, d) in enumerate(zip(lists["color"], lists["depth"]))]
    poses = os.path.join(folder, "poses.txt")
    if os.path.isfile(poses):
        rows = _rows(poses, 7)
        if len(rows) != len(frames):
            raise InputError(poses, None, f"{len(rows)} poses for {len(frames)} frames")
        for frame, (number, f) in zip(frames, rows):
            try:
                frame.cam_to_world = pose_to_matrix([float(x) for x in f[:7]])
            except ValueError as exc:
                raise InputError(poses, f"line {number}", str(exc)) from exc
    return frames


def load_sequence(folder: str, max_difference: float = 0.02) -> list[SequenceFrame]:
    """TUM layout (associations.txt or rgb.txt + depth.txt) or a plain color/ + depth/ folder
    (``layouts.detect_layout`` also tells Record3D, Open3D and ScanNet apart)."""
    if not os.path.isdir(folder):
        raise InputError(folder, None, "sequence folder not found")
    if any(os.path.isfile(os.path.join(folder, n)) for n in ("associations.txt", "rgb.txt")):
        return load_tum_sequence(folder, max_difference)
    return load_folder_sequence(folder)


def parse_frame_range(text: str, count: int, file=None, fld="frames") -> range:
    """``"A:B"`` (B exclusive; either may be omitted, negatives count from the end, as a
    Python slice) into the frame indices it selects; at least one frame."""
    parts = text.split(":") if isinstance(text, str) else []
    if len(parts) != 2:
        raise InputError(file, fld, f"expected 'A:B' (B exclusive), got {text!r}")
    try:
        bounds = [int(p) if p.strip() else None for p in parts]
    except ValueError as exc:
        raise InputError(file, fld, f"expected integers in 'A:B', got {text!r}") from exc
    selected = range(count)[slice(*bounds)]
    if len(selected) == 0:
        raise InputError(file, fld, f"{text!r} selects no frame of {count}")
    return selected
