"""Fixtures shared by the render stage's tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def plane_frame():
    """A fronto-parallel real plane under a white furnace (unoccluded and flat everywhere):
    the renderer and one unfiltered 16-spp frame (seed 1)."""
    from mixray import Renderer
    from mixray.eval.synthetic import plane_capture
    from mixray.io.scene_file import Scene
    from mixray.render.camera import Intrinsics
    from mixray.render.environment import constant_environment
    from mixray.render.tracer import TraceSettings

    intr = Intrinsics(60.0, 60.0, 32.0, 24.0)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 64, 48)
    r = Renderer(Scene(capture, constant_environment(), [], TraceSettings(aa=4, secondary=4)))
    return r, r.render(seed=1, filtered=False)
