"""Shared fixtures: the CPU backend, and small synthetic scenes with analytic answers
(helpers in ``tests/helpers.py``)."""

from __future__ import annotations

import os
import tempfile

import pytest

# Environment set-up cached on disk by the tests stays in a folder of this session.
os.environ.setdefault("MIXRAY_CACHE", tempfile.mkdtemp(prefix="mixray-test-cache-"))

import mixray  # noqa: E402,F401  (configures libLLVM before drjit loads)
from mixray import backend  # noqa: E402

from .helpers import FLOOR_Y, pitched_pose  # noqa: E402

backend.use("cpu")


@pytest.fixture
def floor_scene_parts():
    """A small camera looking 50 degrees down onto a grey real floor y = FLOOR_Y."""
    from mixray.eval.synthetic import plane_capture
    from mixray.render.camera import Intrinsics

    intr = Intrinsics(40.0, 40.0, 24.0, 18.0)
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50))
    return capture, intr


@pytest.fixture(scope="session")
def sunny_floor():
    """The floor of ``floor_scene_parts`` under a one-texel sun (helpers.sun_environment):
    the renderer and one unfiltered 16-spp frame (seed 3), shared by the tracer's and the
    filter's sun tests (the set-up, the sun map's spectrum and bands, takes seconds)."""
    from mixray import Renderer
    from mixray.eval.synthetic import plane_capture
    from mixray.io.scene_file import Scene
    from mixray.render.camera import Intrinsics
    from mixray.render.tracer import TraceSettings

    from .helpers import sun_environment

    intr = Intrinsics(40.0, 40.0, 24.0, 18.0)
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50))
    r = Renderer(Scene(capture, sun_environment(), [], TraceSettings(aa=4, secondary=4)))
    return r, r.render(seed=3, filtered=False)
