"""Synthetic captures with exact depth, for tests and analytic checks."""

from __future__ import annotations

import numpy as np

from ..render.camera import Intrinsics, pixel_directions
from ..render.capture import Capture


def plane_capture(
    point_world,
    normal_world,
    intr: Intrinsics,
    width: int,
    height: int,
    *,
    cam_to_world=None,
    color=(0.5, 0.5, 0.5),
    exposure: float = 1.0,
) -> Capture:
    """A camera looking at an infinite real plane (every pixel must see it)."""
    cam_to_world = np.eye(4) if cam_to_world is None else np.asarray(cam_to_world, float)
    d_cam = pixel_directions(intr, width, height)
    d_world = d_cam @ cam_to_world[:3, :3].T
    o = cam_to_world[:3, 3]
    n = np.asarray(normal_world, float)
    denom = d_world @ n
    t = ((np.asarray(point_world, float) - o) @ n) / denom
    if np.any(~np.isfinite(t)) or np.any(t <= 0):
        raise ValueError("the plane must fill the whole image")
    depth = (t * d_cam[..., 2]).astype(np.float32)
    img = np.ones((height, width, 3), np.float32) * np.asarray(color, np.float32)
    return Capture(color=img, depth_m=depth, intrinsics=intr, cam_to_world=cam_to_world, exposure=exposure)
