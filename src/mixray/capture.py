"""Capture stage: the real RGB-D frame, its camera and the camera rays.

Frames and units
----------------
* Camera frame: OpenCV convention, x right, y down, z forward, metres.
* World frame: the capture's camera frame at identity pose (``cam_to_world``).
* ``color``: linear camera pixel values ("camera units"); 8-bit sRGB is linearised on
  load. Environment radiance times ``exposure`` gives camera units.
* ``depth_m``: z-depth along the optical axis in metres (not distance along the ray);
  0 marks pixels without a measurement.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, OpenCV convention: pixel (i, j)'s centre is at (i, j)."""

    fx: float
    fy: float
    cx: float
    cy: float

    def validate(self, file=None, fld="intrinsics") -> None:
        vals = np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)
        if not np.all(np.isfinite(vals)):
            raise InputError(file, fld, f"intrinsics must be finite numbers, got {vals.tolist()}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(file, fld, f"focal lengths fx, fy must be positive, got {self.fx}, {self.fy}")


@dataclass
class Capture:
    color: np.ndarray  # H x W x 3 float32, linear camera units
    depth_m: np.ndarray  # H x W float32, metres (z-depth); 0 = no data
    intrinsics: Intrinsics
    cam_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    exposure: float | None = 1.0  # camera units per unit env radiance; None = estimate
    color_path: str | None = None
    depth_path: str | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth_m.shape

    def validate(self, file=None) -> None:
        """Check sizes, values and intrinsics; raise InputError naming file and field."""
        if self.color.ndim != 3 or self.color.shape[2] != 3:
            raise InputError(self.color_path or file, "capture.color", f"expected an RGB image, got shape {self.color.shape}")
        if self.depth_m.ndim != 2:
            raise InputError(self.depth_path or file, "capture.depth", f"expected a single-channel depth image, got shape {self.depth_m.shape}")
        if self.color.shape[:2] != self.depth_m.shape:
            raise InputError(
                file, "capture.depth",
                f"color ({self.color_path}) is {self.color.shape[1]}x{self.color.shape[0]} but depth "
                f"({self.depth_path}) is {self.depth_m.shape[1]}x{self.depth_m.shape[0]}: they must be registered, same size",
            )
        if not np.all(np.isfinite(self.color)) or self.color.min() < 0:
            raise InputError(self.color_path or file, "capture.color", "color has NaN/Inf or negative values")
        if not np.all(np.isfinite(self.depth_m)) or self.depth_m.min() < 0:
            raise InputError(self.depth_path or file, "capture.depth", "depth has NaN/Inf or negative values")
        if not np.any(self.depth_m > 0):
            raise InputError(self.depth_path or file, "capture.depth", "depth has no valid (non-zero) pixel")
        self.intrinsics.validate(file)
        if self.exposure is not None and not (np.isfinite(self.exposure) and self.exposure > 0):
            raise InputError(file, "capture.exposure", f"exposure must be a positive number or 'auto', got {self.exposure}")
        if self.cam_to_world.shape != (4, 4) or not np.all(np.isfinite(self.cam_to_world)):
            raise InputError(file, "capture.pose", "pose must be finite")


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB decoding of values in [0, 1]."""
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """sRGB encoding, clipped to [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


def _read_image(path: str, fld: str) -> np.ndarray:
    if not os.path.isfile(path):
        raise InputError(path, fld, "file not found")
    try:
        if path.lower().endswith((".exr", ".hdr")):
            import mitsuba as mi

            return np.array(mi.Bitmap(path), dtype=np.float32)
        import imageio.v3 as iio

        return np.asarray(iio.imread(path))
    except InputError:
        raise
    except Exception as exc:
        raise InputError(path, fld, f"cannot read image: {exc}") from exc


def load_color(path: str) -> np.ndarray:
    """Colour image as H x W x 3 float32 linear values (8/16-bit sRGB decoded, EXR as is)."""
    img = _read_image(path, "capture.color")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] < 3:
        raise InputError(path, "capture.color", f"expected an RGB image, got shape {img.shape}")
    img = img[..., :3]
    if img.dtype == np.uint8:
        return srgb_to_linear(img.astype(np.float32) / 255.0)
    if img.dtype == np.uint16:
        return srgb_to_linear(img.astype(np.float32) / 65535.0)
    return img.astype(np.float32)


def load_depth(path: str, depth_scale: float) -> np.ndarray:
    """Depth in metres: integer PNG divided by ``depth_scale`` (units per metre), float EXR as is."""
    img = _read_image(path, "capture.depth")
    if img.ndim == 3:
        img = img[..., 0]
    if np.issubdtype(img.dtype, np.integer):
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise InputError(path, "capture.depth_scale", f"depth_scale must be positive, got {depth_scale}")
        return (img.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
    return img.astype(np.float32)


def pose_to_matrix(pose) -> np.ndarray:
    """TUM pose ``tx ty tz qx qy qz qw`` (camera-to-world) as a 4x4 matrix."""
    tx, ty, tz, qx, qy, qz, qw = (float(v) for v in pose)
    q = np.array([qx, qy, qz, qw])
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < 1e-8:
        raise ValueError("pose quaternion must be non-zero and finite")
    qx, qy, qz, qw = q / norm
    rot = np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ])
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = (tx, ty, tz)
    return m


# --- Dr.Jit camera model (same code on CPU and GPU) -------------------------------------

def rotate(mat: np.ndarray, v):
    """Apply the 3x3 part of ``mat`` to Dr.Jit vectors ``v``."""
    import mitsuba as mi

    # Python floats: a NumPy scalar times a Dr.Jit array would convert the array to NumPy.
    r = np.asarray(mat, dtype=np.float64)[:3, :3].tolist()
    return mi.Vector3f(
        r[0][0] * v.x + r[0][1] * v.y + r[0][2] * v.z,
        r[1][0] * v.x + r[1][1] * v.y + r[1][2] * v.z,
        r[2][0] * v.x + r[2][1] * v.y + r[2][2] * v.z,
    )


def transform_point(mat: np.ndarray, p):
    """Apply the 4x4 rigid transform ``mat`` to Dr.Jit points ``p``."""
    import mitsuba as mi

    return mi.Point3f(rotate(mat, p) + mi.Vector3f(*(float(v) for v in mat[:3, 3])))


def camera_rays(intr: Intrinsics, cam_to_world: np.ndarray, px, py):
    """World-space rays through image positions ``(px, py)`` (pixels, continuous).

    Returns (origin, unit direction, dir_cam_z); distance t along the ray relates to
    z-depth by ``z = t * dir_cam_z``.
    """
    import drjit as dr
    import mitsuba as mi

    d_cam = dr.normalize(mi.Vector3f((px - intr.cx) / intr.fx, (py - intr.cy) / intr.fy, 1.0))
    origin = mi.Point3f(*(float(v) for v in cam_to_world[:3, 3]))
    return origin, rotate(cam_to_world, d_cam), d_cam.z


def pixel_centre_rays(intr: Intrinsics, cam_to_world: np.ndarray, width: int, height: int):
    """``camera_rays`` through every pixel centre, row-major (pixel i at column i % width)."""
    import drjit as dr
    import mitsuba as mi

    index = dr.arange(mi.UInt32, width * height)
    return camera_rays(intr, cam_to_world, mi.Float(index % width), mi.Float(index // width))


def project(intr: Intrinsics, p_cam):
    """Camera-frame points -> continuous pixel coordinates (u, v), OpenCV convention."""
    return intr.fx * p_cam.x / p_cam.z + intr.cx, intr.fy * p_cam.y / p_cam.z + intr.cy
