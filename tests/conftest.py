"""Shared fixtures: small synthetic scenes with analytic answers."""

from __future__ import annotations

import numpy as np
import pytest

import mixray  # noqa: F401  (configures libLLVM before drjit loads)
from mixray import backend

backend.use("cpu")


def pitched_pose(pitch_deg: float) -> np.ndarray:
    """Camera at the origin, looking down by ``pitch_deg`` (rotation about +x, y down)."""
    a = np.radians(pitch_deg)
    m = np.eye(4)
    # Camera z (forward) tilts towards world +y (down).
    m[:3, :3] = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    return m


FLOOR_Y = 1.0  # metres below the camera (world y points down)


@pytest.fixture
def floor_scene_parts():
    """A small camera looking 50 degrees down onto a grey real floor y = FLOOR_Y."""
    from mixray.capture import Intrinsics
    from mixray.synthetic import plane_capture

    intr = Intrinsics(40.0, 40.0, 24.0, 18.0)
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50))
    return capture, intr


def camera_point(capture, u: float, v: float):
    """World point of the real surface seen at pixel (u, v) (pixel centres are integers)."""
    from mixray.realworld import backproject

    pts = backproject(capture.depth_m, capture.intrinsics)
    p_cam = pts[int(v), int(u)]
    return capture.cam_to_world[:3, :3] @ p_cam + capture.cam_to_world[:3, 3]
