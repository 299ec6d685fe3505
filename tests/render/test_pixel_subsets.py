"""Pixel subsets: influence culling (the bound, the region, and that a culled frame differs
from the full one only where the objects cannot change the picture by more than the
tolerance) and tiled wavefronts (the same buffers as a frame traced at once)."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.culling import ConeRadiance, CullSettings
from mixray.render.environment import make_environment
from mixray.render.tracer import TraceSettings

from ..helpers import FLOOR_Y, pitched_pose, sphere


def test_cone_table_bounds_the_radiance_in_every_cone():
    """For random directions and angles, the table's value is at least the largest texel
    whose centre lies inside the cone (checked by brute force over the map)."""
    rng = np.random.default_rng(1)
    radiance = rng.gamma(0.3, 1.0, (64, 128, 3)).astype(np.float32)
    env = make_environment(radiance, (20.0, 35.0, -10.0))
    cones = ConeRadiance(env)
    v, u = (np.arange(64) + 0.5) / 64, (np.arange(128) + 0.5) / 128
    uu, vv = np.meshgrid(u, v)
    from mixray.render.environment import latlong_to_direction

    texels = np.stack(latlong_to_direction(uu.ravel(), vv.ravel()), -1) @ env.env_to_world.T
    values = radiance.max(axis=2).ravel()
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    beta = rng.uniform(0.5, 60.0, 300)
    bound = cones(d, beta)
    for k in range(300):
        inside = np.degrees(np.arccos(np.clip(texels @ d[k], -1, 1))) <= beta[k]
        assert bound[k] >= values[inside].max(initial=0.0)


def test_bound_holds_where_the_plate_is_brighter_than_its_light():
    """A floor point under a ball of angular radius beta straight above it, in front of a
    bright spot (radiance 10) that fills the ball's cone: the ball takes 10 pi sin^2(beta)
    of E_r, so the composite changes by L_cam 10 pi sin^2(beta) / E_r. With E_r a third of
    pi L_cam / exposure (an implied albedo of 3, as the demo's plate has under its map) the
    change is 1.5 x the tolerance: the pixel must stay traced, which a bound taking E_r >=
    pi L_cam / exposure (albedo <= 1) misses by the factor 3."""
    from mixray.render.culling import CullInputs, cull_region

    plate, exposure, spot = 0.5, 1.0, 10.0
    e_r = np.pi * plate / exposure / 3.0
    tolerance = 0.002
    sin2_beta = 1.5 * tolerance * e_r / (spot * np.pi)  # the change: 1.5 x the tolerance
    radius = np.sqrt(sin2_beta)  # the ball 1 m above the point
    change = plate * spot * np.pi * sin2_beta / e_r
    assert change == pytest.approx(1.5 * tolerance * plate)
    inputs = CullInputs(
        position=np.zeros((1, 1, 3)),
        normal=np.array([[[0.0, 1.0, 0.0]]]),
        plate=np.full((1, 1, 3), plate),
        irradiance_lower=np.full((1, 1, 3), e_r),
        real_radiance_max=plate / exposure,
        cones=lambda d, beta: np.full(len(d), spot),
        irradiance_max=0.0,
        spheres=(np.array([[0.0, 1.0, 0.0]]), np.array([radius]), np.array([0.0])),
        footprint=np.zeros((1, 1), bool),
    )
    assert cull_region(inputs, CullSettings(True, tolerance), reach_px=0).influence[0, 0]


def far_ball_scene(tolerance=0.002):
    """A long floor seen 30 degrees down (the top rows 7 m away), a 2 cm ball near the camera: most of the
    floor is metres from the ball."""
    intr = Intrinsics(60.0, 60.0, 32.0, 24.0)
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 64, 48, cam_to_world=pitched_pose(30))
    env = np.full((32, 64, 3), 0.5, np.float32)
    env[4:8, 20:26] = 20.0  # a bright patch: the ball's shadow from it falls near the ball
    ball = sphere([0.0, FLOOR_Y - 0.02, 1.5], 0.02, albedo=(0.8, 0.8, 0.8))
    return Scene(
        capture, make_environment(env), [ball], TraceSettings(aa=4, secondary=4), cull=CullSettings(True, tolerance)
    )


@pytest.fixture(scope="module")
def culled_and_full():
    r = Renderer(far_ball_scene())
    seeds = range(8)  # 8 x 16 = 128 samples a pixel
    full = np.stack([r.render(seed=s, filtered=False, cull=False).composite for s in seeds])
    culled_frames = [r.render(seed=s, filtered=False, cull=True) for s in seeds]
    return r, full, np.stack([f.composite for f in culled_frames]), culled_frames[0].culled


def test_culled_frame_equals_the_full_one_where_traced(culled_and_full):
    """A pixel's samples do not depend on which others are traced: inside the influence
    region the two frames agree to float rounding, seed by seed (the matte's guard floor,
    a mean over the real pixels, is the only quantity that sees the others)."""
    r, full, culled, mask = culled_and_full
    assert 0.3 < mask.mean() < 0.99  # culling does something here
    inside = ~mask
    assert np.abs(culled[:, inside] - full[:, inside]).max() <= 1e-5 * full.max()
    assert np.array_equal(culled[:, mask], np.broadcast_to(r.scene.capture.color[mask], culled[:, mask].shape))


def test_culled_pixels_change_less_than_the_tolerance_on_converged_frames(culled_and_full):
    """Where culled, the full frame's mean over 128 samples a pixel differs from the plate
    by less than the tolerance (0.2 % of the plate, at least 1.5e-4), plus 4 standard errors
    of that mean."""
    r, full, _, mask = culled_and_full
    plate = r.scene.capture.color
    change = np.abs(full.mean(axis=0) - plate)
    stderr = full.std(axis=0, ddof=1) / np.sqrt(len(full))
    allowed = np.maximum(0.002 * plate, 1.5e-4) + 4 * stderr
    assert np.all(change[mask] <= allowed[mask])


def test_tiled_wavefront_equals_the_whole_frame(monkeypatch):
    """A frame traced in tiles of whole rows (here forced: 4 k lanes a tile) holds the same
    buffers as one traced at once: a sample's numbers depend on its id in the frame alone."""
    import mixray.render.tracer as tracer
    from mixray.render.buffers import to_numpy_buffers

    r = Renderer(far_ball_scene())
    settings = r.trace_settings(seed=5)
    whole = to_numpy_buffers(r.trace(settings), r.realmap.shape_hw)
    monkeypatch.setattr(tracer, "MAX_WAVEFRONT_LANES", 4096)
    tiled = to_numpy_buffers(r.trace(settings), r.realmap.shape_hw)
    for name, value in whole.as_dict().items():
        assert np.array_equal(value, getattr(tiled, name)), name


def test_tiles_of_a_few_rows_equal_the_whole_frame_and_a_hook_can_abandon_them():
    """``Tiling`` of 8 rows: the same buffers as one wavefront, the hook called once a tile
    (ceil(height / 8) times), and an exception it raises stops the frame there."""
    from mixray.render.buffers import to_numpy_buffers
    from mixray.render.tracer import Tiling

    r = Renderer(far_ball_scene())
    settings = r.trace_settings(seed=5)
    whole = to_numpy_buffers(r.trace(settings), r.realmap.shape_hw)
    calls = []
    r.tiling = Tiling(rows=8, before_tile=lambda: calls.append(1))
    tiled = to_numpy_buffers(r.trace(settings), r.realmap.shape_hw)
    assert len(calls) == -(-r.realmap.height // 8)
    for name, value in whole.as_dict().items():
        assert np.array_equal(value, getattr(tiled, name)), name

    class Stop(Exception):
        pass

    def stop_at_third():
        calls.append(1)
        if len(calls) == 3:
            raise Stop

    calls.clear()
    r.tiling = Tiling(rows=8, before_tile=stop_at_third)
    with pytest.raises(Stop):
        r.trace(settings)
    assert len(calls) == 3
