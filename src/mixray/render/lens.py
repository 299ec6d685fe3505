"""Lens distortion, undone at load so every stage keeps its pinhole camera.

The model is OpenCV's (Brown-Conrady, "plumb bob"), coefficients ``(k1, k2, p1, p2, k3)``:
a pinhole point (x, y) = (X / Z, Y / Z) is seen at the distorted normalised position
x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2) (y likewise), r^2 = x^2 + y^2,
then through fx, fy, cx, cy. Undistortion resamples the image onto the pinhole camera of the
same intrinsics and size (cv2.initUndistortRectifyMap / cv2.remap): colour bilinearly, depth
by nearest pixel so no depths are mixed across an edge; depth is registered to colour in the
layouts this applies to (TUM, plain folders, Open3D), so one map serves both.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from ..errors import InputError
from .camera import Intrinsics
from .capture import Capture

NO_DISTORTION = (0.0, 0.0, 0.0, 0.0, 0.0)


def validate_distortion(coeffs, file=None, field="distortion") -> tuple[float, ...]:
    """Five finite OpenCV coefficients ``(k1, k2, p1, p2, k3)`` as a tuple, else InputError."""
    values = np.asarray(coeffs, np.float64).ravel()
    if values.size != 5 or not np.all(np.isfinite(values)):
        raise InputError(file, field, f"expected 5 finite numbers [k1, k2, p1, p2, k3], got {list(coeffs)}")
    return tuple(float(v) for v in values)


def _camera_matrix(intr: Intrinsics) -> np.ndarray:
    return np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])


def undistortion_map(intr: Intrinsics, width: int, height: int, coeffs) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y), H x W float32: for each pinhole pixel, where the distorted image shows it."""
    k = _camera_matrix(intr)
    return cv2.initUndistortRectifyMap(k, np.asarray(coeffs, np.float64), None, k, (width, height), cv2.CV_32FC1)


def displacement_px(intr: Intrinsics, width: int, height: int, coeffs) -> np.ndarray:
    """H x W: how far (pixels) undistortion moves each pixel's content."""
    mx, my = undistortion_map(intr, width, height, coeffs)
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    return np.hypot(mx - u, my - v)


def undistort(capture: Capture, coeffs) -> Capture:
    """The capture resampled onto its pinhole camera (same intrinsics and size). Colour beyond
    the distorted image's edge repeats the edge pixel; depth there is 0 (no data)."""
    if coeffs is None or not any(coeffs):
        return capture
    h, w = capture.shape
    mx, my = undistortion_map(capture.intrinsics, w, h, coeffs)
    color = cv2.remap(capture.color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    depth = cv2.remap(capture.depth_m, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return replace(capture, color=color.astype(np.float32), depth_m=depth.astype(np.float32))
