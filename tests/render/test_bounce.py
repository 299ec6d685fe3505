"""Shadowed bounce light (``render.tracer.bounce``): a virtual surface's light from a real
pixel is the plate times that pixel's E_rv / E_r, so the floor in an object's shadow lights
the object less."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render import tracer
from mixray.render.buffers import to_numpy_buffers
from mixray.render.camera import Intrinsics
from mixray.render.environment import make_environment
from mixray.render.tracer import TraceSettings, bounce

from ..helpers import FLOOR_Y, pitched_pose, sphere

RADIUS_M = 0.15


def ball_on_floor(shadowed_bounce: bool = True) -> Scene:
    """A white ball resting on a grey floor seen 40 degrees down, lit by a bright patch 45
    degrees up behind it (world +z) and a dim rest of the sky: the ball's shadow falls
    towards the camera, on the floor its camera-facing lower half looks at."""
    intr = Intrinsics(80.0, 80.0, 32.0, 24.0)
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 64, 48, cam_to_world=pitched_pose(40))
    env = np.full((32, 64, 3), 0.05, np.float32)
    env[6:10, 29:35] = 200.0  # v = arccos(-d_y) / pi ~ 0.25, u = atan2(d_x, d_z) / 2 pi + 0.5 ~ 0.5
    ball = sphere([0.0, FLOOR_Y - RADIUS_M, 1.2], RADIUS_M, albedo=(0.8, 0.8, 0.8))
    return Scene(
        capture, make_environment(env), [ball], TraceSettings(aa=2, secondary=4, shadowed_bounce=shadowed_bounce)
    )


@pytest.fixture(scope="module")
def renderer():
    return Renderer(ball_on_floor())


def _bounce_light(r, settings, ratio: float) -> np.ndarray:
    """E_ind_v of the virtual pixels traced with every real pixel's radiance times ``ratio``."""
    first = to_numpy_buffers(r.trace(settings), r.realmap.shape_hw)
    virtual_px = np.flatnonzero(first.M.ravel() < 1).astype(np.uint32)
    scene = bounce.shadowed_scene(r.trace_scene, np.full((*r.realmap.shape_hw, 3), ratio, np.float32))
    again = to_numpy_buffers(tracer.trace(scene, settings, None, virtual_px), r.realmap.shape_hw)
    return first.E_ind_v.reshape(-1, 3)[virtual_px], again.E_ind_v.reshape(-1, 3)[virtual_px]


def test_bounce_light_scales_with_the_real_pixels_ratio(renderer):
    """The same rays again: ratio 1 gives the first pass's E_ind_v bit for bit, ratio 0 leaves
    the ball's light from itself alone, and E_ind_v is linear in the ratio (0.5: the mean of
    the two) because only the real hits' radiance changes; a ratio above MAX_RATIO is
    clipped to it."""
    settings = renderer.trace_settings(seed=3)
    first, one = _bounce_light(renderer, settings, 1.0)
    _, zero = _bounce_light(renderer, settings, 0.0)
    _, half = _bounce_light(renderer, settings, 0.5)
    _, two = _bounce_light(renderer, settings, bounce.MAX_RATIO)
    _, five = _bounce_light(renderer, settings, 5.0)
    assert np.array_equal(one, first)
    assert zero.mean() < 0.5 * one.mean()  # most of the ball's indirect light comes from the floor
    np.testing.assert_allclose(half, 0.5 * (zero + one), rtol=1e-5, atol=1e-6 * one.max())
    assert np.array_equal(two, five)


def test_the_floor_in_the_balls_shadow_lights_its_lower_half_less():
    """With the shadowed bounce the ball's lower half (the pixels below its centre's row)
    takes less indirect light: the floor it faces lies in its shadow (the patch's light is
    blocked there). Every other buffer is the same bit for bit (the same rays), so
    real pixels' composite is unchanged."""
    plain, shadowed = Renderer(ball_on_floor(False)), Renderer(ball_on_floor(True))
    seeds = range(4)
    a = [plain.render(seed=s, filtered=False) for s in seeds]
    b = [shadowed.render(seed=s, filtered=False) for s in seeds]
    for fa, fb in zip(a, b):
        for name, value in fa.buffers.as_dict().items():
            if name not in bounce.BOUNCE_BUFFERS:
                assert np.array_equal(value, getattr(fb.buffers, name)), name
        real = fa.buffers.M == 1
        assert np.array_equal(fa.composite[real], fb.composite[real])
    virtual = a[0].buffers.M < 1
    rows = np.nonzero(virtual)[0]
    lower = virtual & (np.arange(virtual.shape[0])[:, None] > rows.mean())
    e_plain = np.mean([f.buffers.E_ind_v[lower].mean() for f in a])
    e_shadowed = np.mean([f.buffers.E_ind_v[lower].mean() for f in b])
    assert e_shadowed < 0.8 * e_plain
