"""The same-input peer (eval.same_input): Debevec's differential rendering on what mixray
knows, with the real albedo recovered as k = pi L_cam / E_r from mixray's converged E_r."""

from __future__ import annotations

import numpy as np

from mixray import Renderer
from mixray.eval.filter_quality import mean_frames
from mixray.eval.same_input import SameInputPeer, differential_composite, real_albedo
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.environment import make_environment

from ..helpers import sphere

W, H = 40, 30
INTR = Intrinsics(36.0, 36.0, 19.5, 14.5)


def test_real_albedo_is_pi_radiance_over_irradiance_clipped():
    l_cam = np.array([[[0.1, 0.5, 2.0]]], np.float32)
    e_r = np.array([[[np.pi, np.pi, np.pi]]], np.float32)
    np.testing.assert_allclose(real_albedo(l_cam, e_r), [[[0.1, 0.5, 1.0]]], rtol=1e-6)
    assert real_albedo(l_cam, np.zeros_like(e_r)).max() == 0.0


def test_differential_composite_mixes_by_the_real_fraction():
    """Real pixel: plate + the change; virtual pixel: the render with objects; half: the mean."""
    plate, with_o, without = (np.full((1, 3, 3), v, np.float32) for v in (0.5, 0.2, 0.4))
    m = np.array([[1.0, 0.0, 0.5]], np.float32)
    out = differential_composite(plate, with_o, without, m)
    np.testing.assert_allclose(out[0, :, 0], [0.3, 0.2, 0.25], rtol=1e-6)


def test_the_peer_reproduces_the_plate_where_the_objects_change_nothing():
    """A grey wall (L_cam 0.4, exposure 1) at 2 m under a uniform sky of radiance 1 and a
    black sphere in front of it: mixray's converged real-only E_r (32 x 16 spp: its mean
    0.993 pi, the table's quadrature of this small map, and 4.6 % noise a pixel) gives an
    albedo of pi 0.4 / E_r ~ 0.4, so the peer's real-only render is the plate again (inner
    pixels, mean within 1 %: it came to 0.402); the differential composite is black on the
    sphere and darker than the plate on the wall around it (its shadow and occlusion)."""
    capture = plane_capture((0, 0, 2.0), (0, 0, -1.0), INTR, W, H, color=(0.4, 0.4, 0.4))
    env = make_environment(np.ones((16, 32, 3), np.float32))
    scene = Scene(capture=capture, environment=env, objects=[sphere((0.0, 0.0, 1.5), 0.2)])
    renderer = Renderer(scene)
    _, converged = mean_frames(renderer, range(32))
    peer = SameInputPeer.of(scene, renderer.realmap.depth_filled_m, converged, 1.0)

    import mitsuba as mi

    bare = np.array(mi.render(peer.without_objects, spp=64, seed=3), np.float32)[..., :3]
    np.testing.assert_allclose(bare[1:-1, 1:-1].reshape(-1, 3).mean(0), 0.4, rtol=0.01)
    out = peer.render(spp=16, seed=3)
    centre = out[H // 2 - 1 : H // 2 + 1, W // 2 - 1 : W // 2 + 1]
    assert centre.max() < 0.05
    ring = converged.M > 0.99
    ring &= np.hypot(*np.meshgrid(np.arange(W) - 19.5, np.arange(H) - 14.5)) < 9
    assert out[ring].mean() < 0.4 - 0.02  # the sphere's shadow and occlusion on the wall around it


def test_peer_curves_fall_as_monte_carlo_and_the_record_reads_them():
    """On the wall-and-sphere scene the peer's error against its own converged answer
    (noise-corrected from two halves) falls with the samples as 1 / sqrt(spp) would (64 spp
    at most a quarter of 1 spp's, 1/8 ideally; the converged answer's 512 spp leave 1/22 of
    1 spp's noise); the record's speed-up is the fitted time to mixray's error over the frame
    time, and the converged peer's RMSE against itself is 0."""
    from mixray.eval.accuracy import time_to_reach
    from mixray.eval.same_input import peer_curves, peer_record

    capture = plane_capture((0, 0, 2.0), (0, 0, -1.0), INTR, W, H, color=(0.4, 0.4, 0.4))
    env = make_environment(np.ones((16, 32, 3), np.float32))
    scene = Scene(capture=capture, environment=env, objects=[sphere((0.0, 0.0, 1.5), 0.2, albedo=(0.5, 0.5, 0.5))])
    renderer = Renderer(scene)
    _, converged = mean_frames(renderer, range(4))
    curves = peer_curves(SameInputPeer.of(scene, renderer.realmap.depth_filled_m, converged, 1.0))
    plain = {c["spp"]: c["rmse"] for c in curves["plain"]}
    assert plain[64] < 0.25 * plain[1]
    record = peer_record(curves, curves["converged"], plain[16], 0.5)
    assert record["peer_method_error_rmse"] == 0.0
    assert record["speedup_vs_peer"] == time_to_reach(curves["plain"], plain[16])[0] / 0.5
