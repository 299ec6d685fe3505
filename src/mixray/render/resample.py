"""Capture resampling: fitting a capture to a pixel budget, joint bilateral upsampling of a
low-resolution depth map, and registering a depth camera's map into the colour camera.

Pixel centres are at integers (``render.camera``): an image scaled by ``s`` maps pixel
position ``x`` to ``(x + 0.5) s - 0.5``, so the intrinsics scale as ``f' = f s`` and
``c' = (c + 0.5) s - 0.5``. Depth is z-depth in metres, 0 = no data; colour is linear.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np

from ..io.images import linear_to_srgb
from .camera import Intrinsics, backproject
from .capture import Capture

DEFAULT_MAX_PIXELS = 640 * 480  # [render] max_pixels: a TUM frame's size


def fitted_size(width: int, height: int, max_pixels: int | None) -> tuple[int, int]:
    """(width, height) scaled by one factor s <= 1 to at most ``max_pixels`` pixels (None: as is)."""
    if max_pixels is None or width * height <= max_pixels:
        return width, height
    s = math.sqrt(max_pixels / (width * height))
    return max(1, math.floor(width * s + 1e-9)), max(1, math.floor(height * s + 1e-9))


def scale_intrinsics(intr: Intrinsics, sx: float, sy: float) -> Intrinsics:
    """The intrinsics of an image scaled by ``sx`` across and ``sy`` down (pixel centres at integers)."""
    return Intrinsics(intr.fx * sx, intr.fy * sy, (intr.cx + 0.5) * sx - 0.5, (intr.cy + 0.5) * sy - 0.5)


def resize_color(color: np.ndarray, width: int, height: int) -> np.ndarray:
    """Colour (linear) resized to ``width`` x ``height`` by area averaging (OpenCV INTER_AREA)."""
    if color.shape[1] == width and color.shape[0] == height:
        return color
    return cv2.resize(np.ascontiguousarray(color, np.float32), (width, height), interpolation=cv2.INTER_AREA)


def resize_depth(depth_m: np.ndarray, width: int, height: int) -> np.ndarray:
    """Depth resized by taking, for each output pixel, the input pixel under its centre: no
    depth is mixed across an edge (an average would float between foreground and background)."""
    h, w = depth_m.shape
    cols = np.clip(np.floor((np.arange(width) + 0.5) * (w / width)).astype(np.int64), 0, w - 1)
    rows = np.clip(np.floor((np.arange(height) + 0.5) * (h / height)).astype(np.int64), 0, h - 1)
    return np.ascontiguousarray(depth_m[rows[:, None], cols[None, :]])


def fit_capture(capture: Capture, max_pixels: int | None) -> Capture:
    """The capture downsampled (colour by area, depth by nearest centre) to at most
    ``max_pixels`` pixels, its intrinsics scaled to match; unchanged when it fits."""
    h, w = capture.shape
    width, height = fitted_size(w, h, max_pixels)
    if (width, height) == (w, h):
        return capture
    return replace(
        capture,
        color=resize_color(capture.color, width, height),
        depth_m=resize_depth(capture.depth_m, width, height),
        intrinsics=scale_intrinsics(capture.intrinsics, width / w, height / h),
    )


def joint_bilateral_upsample(
    depth_lo: np.ndarray,
    guide: np.ndarray,
    sigma_spatial: float = 1.0,
    sigma_range: float = 0.1,
    radius: int = 2,
) -> np.ndarray:
    """Depth (h x w, metres, 0 = none) upsampled to the guide's size (H x W x 3, linear
    colour covering the same field of view) by joint bilateral upsampling (Kopf et al.,
    SIGGRAPH 2007): each output pixel averages the depth samples within ``radius`` low-res
    pixels of its position (a 2 radius x 2 radius window), weighted by a spatial Gaussian (``sigma_spatial`` low-res
    pixels: the two nearest samples each way dominate) times a Gaussian of the colour
    difference between the output pixel and the guide under each sample (``sigma_range`` in
    sRGB-coded [0, 1] units, about 25 of 255 levels: above JPEG and sensor noise, below the
    contrast of an object against its background, so depth stays on its side of a colour
    edge). Zero depths take no part; where no sample has weight the result is 0."""
    h, w = depth_lo.shape
    height, width = guide.shape[:2]
    g = linear_to_srgb(guide)  # colour differences closer to what edges show than linear values
    g_lo = g[_centres(h, height)[:, None], _centres(w, width)[None, :]]  # the guide under each sample
    # Output pixel centres in low-res pixel coordinates.
    xs = (np.arange(width) + 0.5) * (w / width) - 0.5
    ys = (np.arange(height) + 0.5) * (h / height) - 0.5
    x0, y0 = np.floor(xs).astype(np.int64), np.floor(ys).astype(np.int64)
    num = np.zeros((height, width), np.float64)
    den = np.zeros((height, width), np.float64)
    for dy in range(-radius + 1, radius + 1):
        qy = y0 + dy
        wy = np.exp(-((ys - qy) ** 2) / (2 * sigma_spatial**2)) * ((qy >= 0) & (qy < h))
        qy = np.clip(qy, 0, h - 1)
        for dx in range(-radius + 1, radius + 1):
            qx = x0 + dx
            wx = np.exp(-((xs - qx) ** 2) / (2 * sigma_spatial**2)) * ((qx >= 0) & (qx < w))
            qx = np.clip(qx, 0, w - 1)
            d = depth_lo[qy[:, None], qx[None, :]]
            diff = g - g_lo[qy[:, None], qx[None, :]]
            weight = wy[:, None] * wx[None, :] * np.exp(-np.sum(diff * diff, -1) / (2 * sigma_range**2)) * (d > 0)
            num += weight * d
            den += weight
    return np.where(den > 1e-12, num / np.maximum(den, 1e-300), 0.0).astype(np.float32)


def _centres(n_lo: int, n_hi: int) -> np.ndarray:
    """Index of the high-res pixel under each low-res pixel's centre (same field of view)."""
    return np.clip(np.round((np.arange(n_lo) + 0.5) * (n_hi / n_lo) - 0.5).astype(np.int64), 0, n_hi - 1)


def register_depth(
    depth_m: np.ndarray,
    depth_intr: Intrinsics,
    depth_to_color: np.ndarray,
    color_intr: Intrinsics,
    size: tuple[int, int],
) -> np.ndarray:
    """A depth camera's map (metres) seen from the colour camera (``size`` = (width, height),
    ``color_intr``): every depth pixel is back-projected, moved by ``depth_to_color`` (4 x 4,
    depth-camera to colour-camera frame) and splatted over the colour pixels its footprint
    covers, the nearest surface winning (z-buffer). Returns z-depth in the colour camera."""
    width, height = size
    pts = backproject(depth_m, depth_intr).reshape(-1, 3)
    z_d = depth_m.reshape(-1)
    valid = z_d > 0
    pts, z_d = pts[valid].astype(np.float64), z_d[valid]
    pts = pts @ depth_to_color[:3, :3].T + depth_to_color[:3, 3]
    front = pts[:, 2] > 1e-6
    pts, z_d = pts[front], z_d[front]
    z = pts[:, 2]
    u, v = color_intr.project(pts[:, 0], pts[:, 1], z)
    # Half the footprint of one depth pixel in colour pixels (5 % overlap: no cracks between neighbours).
    hu = 0.525 * color_intr.fx / depth_intr.fx * z_d / z
    hv = 0.525 * color_intr.fy / depth_intr.fy * z_d / z
    reach = int(math.ceil(max(hu.max(initial=0.0), hv.max(initial=0.0))))
    zbuf = np.full(width * height, np.inf)
    iu, iv = np.round(u).astype(np.int64), np.round(v).astype(np.int64)
    for dy in range(-reach, reach + 1):
        for dx in range(-reach, reach + 1):
            x, y = iu + dx, iv + dy
            hit = (np.abs(x - u) <= hu) & (np.abs(y - v) <= hv) & (x >= 0) & (x < width) & (y >= 0) & (y < height)
            np.minimum.at(zbuf, y[hit] * width + x[hit], z[hit])
    return np.where(np.isfinite(zbuf), zbuf, 0.0).reshape(height, width).astype(np.float32)
