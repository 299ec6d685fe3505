"""Capture stage: the real RGB-D frame and its camera.

``color`` is in linear camera pixel values ("camera units"; 8-bit sRGB is linearised on
load); environment radiance times ``exposure`` gives camera units. ``depth_m`` is z-depth
in metres, 0 where the sensor measured nothing. Frames: ``render.camera``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..io.images import read_image, read_linear_rgb
from .camera import Intrinsics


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
            raise InputError(
                self.color_path or file, "capture.color", f"expected an RGB image, got shape {self.color.shape}"
            )
        if self.depth_m.ndim != 2:
            raise InputError(
                self.depth_path or file,
                "capture.depth",
                f"expected a single-channel depth image, got shape {self.depth_m.shape}",
            )
        if self.color.shape[:2] != self.depth_m.shape:
            raise InputError(
                file,
                "capture.depth",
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
            raise InputError(
                file, "capture.exposure", f"exposure must be a positive number or 'auto', got {self.exposure}"
            )
        if self.cam_to_world.shape != (4, 4) or not np.all(np.isfinite(self.cam_to_world)):
            raise InputError(file, "capture.pose", "pose must be finite")


def load_color(path: str) -> np.ndarray:
    """Colour image as H x W x 3 float32 linear values (8/16-bit sRGB decoded, EXR as is)."""
    return read_linear_rgb(path, "capture.color")[0]


def load_depth(path: str, depth_scale: float) -> np.ndarray:
    """Depth in metres: integer PNG divided by ``depth_scale`` (units per metre), float EXR as is."""
    img = read_image(path, "capture.depth")
    if img.ndim == 3:
        img = img[..., 0]
    if np.issubdtype(img.dtype, np.integer):
        if not (np.isfinite(depth_scale) and depth_scale > 0):
            raise InputError(path, "capture.depth_scale", f"depth_scale must be positive, got {depth_scale}")
        return (img.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
    return img.astype(np.float32)
