"""The temporal stage (render.temporal) and the filter's narrowing rule
(render.filtering.accumulation): reprojection against analytic shifts, rejection, the
blend's sample count, the gradient reset, the glossy kind's history and its cap, and the
rule itself."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mixray.render.buffers import Buffers
from mixray.render.camera import Intrinsics, backproject
from mixray.render.filtering.accumulation import narrowed_sigma
from mixray.render.temporal import Geometry, TemporalAccumulator, TemporalSettings, View, camera_points, warp

W, H = 40, 30
INTR = Intrinsics(40.0, 40.0, 19.5, 14.5)
DEPTH = 2.0  # metres: a fronto-parallel wall


def wall_frame(x_m: float, rng, field=lambda p: 1.0 + 0.1 * p[..., 0], noise: float = 0.2, object_id=None):
    """NumPy buffers of a camera at x = ``x_m`` facing a wall at z = DEPTH whose direct
    irradiance is ``field`` (world points -> value) with relative Gaussian ``noise``; the
    pixels where ``object_id`` (H x W) is > 0 see a virtual surface instead."""
    pose = np.eye(4)
    pose[0, 3] = x_m
    pts = backproject(np.full((H, W), DEPTH, np.float32), INTR) + pose[:3, 3]
    n = np.broadcast_to(np.array([0, 0, -1], np.float32), (H, W, 3)).copy()
    value = field(pts)[..., None] * np.ones(3, np.float32)
    ids = np.zeros((H, W), np.uint32) if object_id is None else object_id.astype(np.uint32)
    m = (ids == 0).astype(np.float32)

    def noisy():
        return (value * (1 + noise * rng.standard_normal((H, W, 3)))).astype(np.float32)

    zero = np.zeros((H, W, 3), np.float32)
    real, virt = m[..., None], 1 - m[..., None]
    b = Buffers(
        E_dir_r=noisy() * real,
        E_dir_rv=noisy() * real,
        E_ind_r=zero,
        E_ind_rv=zero,
        E_dir_v=noisy() * virt,
        E_ind_v=zero,
        L_glossy=noisy() * virt,
        M=m,
        object_id=ids,
        position=pts.astype(np.float32),
        normal=n,
        position_r=pts.astype(np.float32),
        normal_r=n,
        position_v=pts.astype(np.float32),
        normal_v=n,
    )
    return b, View(INTR, pose)


def test_reprojection_of_a_shifted_camera_is_exact_on_a_linear_field():
    """A camera moved 5 cm sideways at 2 m (a 1-pixel shift, here plus 0.25 of a pixel):
    bilinear reprojection of a field linear in world x is exact (to float32) on the pixels
    seen by all four taps; the valid pixels are the overlap: all but the last column."""
    rng = np.random.default_rng(0)
    shift_px = 1.25
    prev, prev_view = wall_frame(0.0, rng, noise=0.0)
    cur, cur_view = wall_frame(shift_px * DEPTH / INTR.fx, rng, noise=0.0)
    s = TemporalSettings()
    geom = [
        Geometry(camera_points(b.position_r, v)[..., 2], b.normal_r, np.zeros((H, W), np.int32))
        for b, v in ((prev, prev_view), (cur, cur_view))
    ]
    warped, valid = warp(geom[0], prev_view, prev.E_dir_r, cur.position_r, geom[1], s)
    assert valid[:, : W - 1].all() and not valid[:, W - 1].any()
    inner = (slice(None), slice(0, W - 2))  # all four taps inside (column W - 2 keeps its one inside tap)
    np.testing.assert_allclose(warped[inner], cur.E_dir_r[inner], rtol=1e-5)
    np.testing.assert_allclose(warped[:, W - 2], prev.E_dir_r[:, W - 1], rtol=1e-6)


@pytest.mark.parametrize("change", ["object_id", "depth", "normal"])
def test_history_is_rejected_where_the_surface_disagrees(change):
    """A previous frame with another object id, a depth 10 % off (tolerance 2 %) or a normal
    turned 40 degrees (tolerance 25) gives no valid tap."""
    rng = np.random.default_rng(1)
    b, view = wall_frame(0.0, rng, noise=0.0)
    s = TemporalSettings()
    z = camera_points(b.position_r, view)[..., 2]
    key = np.ones((H, W), np.int32)
    cur = Geometry(z, b.normal_r, key)
    turned = np.array([np.sin(np.radians(40)), 0, -np.cos(np.radians(40))], np.float32)
    prev = {
        "object_id": Geometry(z, b.normal_r, key + 1),
        "depth": Geometry(z * 1.1, b.normal_r, key),
        "normal": Geometry(z, np.broadcast_to(turned, (H, W, 3)), key),
    }[change]
    _, valid = warp(prev, view, b.E_dir_r, b.position_r, cur, s)
    assert not valid.any()
    _, same = warp(cur, view, b.E_dir_r, b.position_r, cur, s)
    assert same.all()


def test_static_history_averages_frames_and_counts_their_samples():
    """A still camera and scene, 8 frames of independent 20 % noise: with the gradient test
    off the result is the running mean (exactly the mean of the 8 frames' buffers), and the
    effective samples per pixel are 8 x 16; E_r and E_rv share it."""
    rng = np.random.default_rng(2)
    acc = TemporalAccumulator(TemporalSettings(gradient_keep=1e9, gradient_reset=2e9))
    frames = [wall_frame(0.0, rng) for _ in range(8)]
    for b, view in frames:
        out, spp = acc(b, view, 16)
    for name in ("E_dir_r", "E_dir_rv"):
        mean = np.mean([getattr(b, name) for b, _ in frames], axis=0)
        np.testing.assert_allclose(getattr(out, name), mean, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(spp[name], 8 * 16, rtol=1e-5)
    assert spp["E_dir_r"] is spp["E_dir_rv"]  # one array: the filter keeps the pair's shared kernel


def test_history_length_is_capped_and_the_noise_settles_at_the_exponential_mean():
    """Beyond max_history (4) frames alpha stays 1/4: the effective frames of an exponential
    mean are (2 - alpha) / alpha = 7, so the samples per pixel settle at 7 x 16."""
    rng = np.random.default_rng(3)
    acc = TemporalAccumulator(TemporalSettings(max_history=4, gradient_keep=1e9, gradient_reset=2e9))
    for _ in range(40):
        _, spp = acc(*wall_frame(0.0, rng), 16)
    np.testing.assert_allclose(spp["E_dir_r"], 7 * 16, rtol=1e-3)


def test_a_change_of_light_resets_the_history_and_noise_alone_does_not():
    """After 8 still frames the light drops by half: the gradient test (4 sigma of the
    5 x 5 window's mean, 20 % per-pixel noise) drops the history on every interior pixel, so
    the result is the new frame's; with the light unchanged, no pixel is reset (the test's
    threshold of 2 sigma on the window mean, false alarms ~5 % would shorten a few)."""
    for drop in (True, False):
        rng = np.random.default_rng(4)
        acc = TemporalAccumulator()
        for _ in range(8):
            acc(*wall_frame(0.0, rng), 16)
        darker = (lambda p: 0.5 + 0.05 * p[..., 0]) if drop else (lambda p: 1.0 + 0.1 * p[..., 0])
        b, view = wall_frame(0.0, rng, field=darker)
        out, spp = acc(b, view, 16)
        inner = (slice(3, H - 3), slice(3, W - 3))
        if drop:
            np.testing.assert_allclose(out.E_dir_r[inner], b.E_dir_r[inner], rtol=1e-6)
            np.testing.assert_allclose(spp["E_dir_r"][inner], 16, rtol=1e-6)
        else:
            assert np.median(spp["E_dir_r"][inner]) == pytest.approx(9 * 16, rel=1e-4)
            assert np.mean(spp["E_dir_r"][inner] < 16 * 2) < 0.01


def glossy_frame(x_m: float, rng, ids, lobe_scale: float, exponent: float = 99.0):
    """``wall_frame`` whose virtual pixels are glossy (Phong ``exponent``): the lobe's
    noise-free expectation L_glossy_expected = ``lobe_scale`` (it changes with the view),
    L_glossy_free its noisy estimate, a noisy scene part of 0.1 and L_glossy = 0.6 of the
    free lobe plus the scene part."""
    b, view = wall_frame(x_m, rng, object_id=ids)
    virt = (ids > 0)[..., None].astype(np.float32)
    expected = np.full((H, W, 3), lobe_scale, np.float32) * virt

    def noisy(x):
        return (x * (1 + 0.2 * rng.standard_normal((H, W, 3)))).astype(np.float32)

    free, scene = noisy(expected), noisy(0.1 * virt)
    b = replace(
        b,
        L_glossy_expected=expected,
        L_glossy_free=free,
        L_glossy_scene=scene,
        L_glossy=(0.6 * free + scene).astype(np.float32),
        phong_exponent=(ids > 0).astype(np.float32) * exponent,
    )
    return b, view


def test_glossy_history_blends_the_term_with_its_expectation():
    """A still camera (no turn, no cap) and the lobe's expectation changing every frame (1,
    2, 4): L_glossy, its parts and L_glossy_expected are each the mean of the three frames
    (the control variate F(L_free) - E[L_free] stays consistent), 3 x 16 samples per
    pixel, one array for all four; real pixels keep their own."""
    rng = np.random.default_rng(5)
    ids = np.zeros((H, W), np.uint32)
    ids[10:20, 10:20] = 1
    acc = TemporalAccumulator(TemporalSettings(gradient_keep=1e9, gradient_reset=2e9))
    frames = [glossy_frame(0.0, rng, ids, scale) for scale in (1.0, 2.0, 4.0)]
    for b, view in frames:
        out, spp = acc(b, view, 16, [np.eye(4)])
    block = (slice(10, 20), slice(10, 20))
    for name in ("L_glossy", "L_glossy_free", "L_glossy_scene", "L_glossy_expected"):
        mean = np.mean([getattr(b, name)[block] for b, _ in frames], axis=0)
        np.testing.assert_allclose(getattr(out, name)[block], mean, rtol=1e-5, err_msg=name)
        assert spp[name] is spp["L_glossy"]
    np.testing.assert_allclose(spp["L_glossy"][block], 3 * 16, rtol=1e-5)
    real = np.ones((H, W), bool)
    real[block] = False
    np.testing.assert_array_equal(out.L_glossy[real], frames[-1][0].L_glossy[real])


def test_glossy_history_is_capped_by_the_view_turn_and_moved_objects_keep_none():
    """A camera moving 5 cm a frame at 2 m turns the view of the centre by 0.025 rad: with a
    Phong exponent of 99 (lobe width 0.1 rad) and ``lobe_lag`` 0.5 the glossy history is
    capped at 2 frames, whose exponential mean counts (2 - 1/2) / (1/2) = 3 frames: 48
    samples, while the diffuse virtual buffers grow to 6 x 16. An object that moved keeps no
    history of either."""
    rng = np.random.default_rng(6)
    ids = np.zeros((H, W), np.uint32)
    ids[10:20, 22:32] = 1  # 17:27 in the last frame, around the optical axis (column 19.5)
    acc = TemporalAccumulator(TemporalSettings(gradient_keep=1e9, gradient_reset=2e9, lobe_lag=0.5))
    for k in range(6):
        b, view = glossy_frame(0.05 * k, rng, np.roll(ids, -k, axis=1), 1.0)  # the object still in the world
        out, spp = acc(b, view, 16, [np.eye(4)])
    centre = (slice(14, 16), slice(19, 21))  # 0.0125 rad off the axis: the turn is 0.025 rad to 2e-4
    np.testing.assert_allclose(spp["L_glossy"][centre], 48, rtol=0.01)
    np.testing.assert_allclose(spp["E_dir_v"][centre], 6 * 16, rtol=1e-4)
    moved = np.eye(4)
    moved[0, 3] = 0.1
    b, view = glossy_frame(0.05 * 5, rng, np.roll(ids, -5, axis=1), 1.0)
    out, spp = acc(b, view, 16, [moved])
    np.testing.assert_allclose(spp["L_glossy"][centre], 16, rtol=1e-6)
    np.testing.assert_allclose(spp["E_dir_v"][centre], 16, rtol=1e-6)


def test_a_moved_object_resets_the_real_pixels_it_changes_and_no_others():
    """When an object moves, the real pixels where E_rv != E_r (its shadow and bounce light,
    widened by 2 pixels) in this frame or the last start afresh; real pixels it does not
    change (E_rv == E_r: the pair shares its rays) keep their history."""
    rng = np.random.default_rng(6)
    acc = TemporalAccumulator(TemporalSettings(gradient_keep=1e9, gradient_reset=2e9))
    shadow = np.zeros((H, W), bool)
    shadow[5:10, 5:10] = True
    ids = np.zeros((H, W), np.uint32)
    ids[20:25, 30:35] = 1
    moved = np.eye(4)
    moved[0, 3] = 0.1
    for placements in ([np.eye(4)], [np.eye(4)], [moved]):
        b, view = wall_frame(0.0, rng, object_id=ids)
        b = replace(b, E_dir_rv=np.where(shadow[..., None], 0.5 * b.E_dir_rv, b.E_dir_r))
        _, spp = acc(b, view, 16, placements)
    np.testing.assert_allclose(spp["E_dir_r"][shadow], 16)
    np.testing.assert_allclose(spp["E_dir_r"][3:12, 3:12][~shadow[3:12, 3:12]], 16)  # the 2-pixel margin
    far = np.zeros((H, W), bool)
    far[:, 15:28] = True
    np.testing.assert_allclose(spp["E_dir_r"][far], 48, rtol=1e-5)


def test_the_filter_narrows_as_sample_count_grows_and_never_blurs_a_converged_answer():
    """sigma(N) = sigma_band min(1, (16 / N)^(1/4)): unchanged up to 16 spp, halved at
    16 x 16 (16^(1/4) = 2), monotone, below 1e-4 of the band's by 1e20 samples; the same on
    Dr.Jit arrays."""
    import drjit as dr
    import mitsuba as mi

    sigma = np.full(6, 3.0)
    spp = np.array([1.0, 16.0, 256.0, 4096.0, 1e6, 1e20])
    out = narrowed_sigma(sigma, spp)
    np.testing.assert_allclose(out[:4], [3.0, 3.0, 1.5, 0.75])
    assert np.all(np.diff(out) <= 0) and out[-1] < 3e-4
    device = narrowed_sigma(mi.Float(sigma), mi.Float(spp))
    np.testing.assert_allclose(np.asarray(device), out, rtol=1e-5)
    assert dr.width(device) == 6


def test_a_filter_given_converged_buffers_returns_them(plane_frame):
    """The filter on a noisy frame with 1e20 effective samples returns its input (to the
    packing's 9-bit mantissas, 2^-9 relative), while at the frame's own 16 spp it smooths it
    (differences far above that)."""
    renderer, frame = plane_frame
    b = frame.buffers
    names = ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv")
    huge = {k: np.full(b.M.shape, 1e20, np.float32) for k in names}
    same, _ = renderer.filter(b, None, huge)
    smooth, _ = renderer.filter(b, None, None)
    real = b.M > 0
    for k in names:
        ref = getattr(b, k)[real]
        scale = np.abs(ref).max()
        assert np.abs(same[k][real] - ref).max() <= 2**-8 * scale, k
        if k.startswith("E_dir"):  # a lone plane has no bounce light (E_ind = 0)
            assert np.abs(smooth[k][real] - ref).max() > 2**-4 * scale, k


def test_renderer_hook_accumulates_between_trace_and_filter(plane_frame):
    """Renderer.render(history=...) at a still pose: the second unfiltered frame's buffers are
    the mean of the two traced frames' (gradient test off), timed as "temporal"."""
    renderer, _ = plane_frame
    acc = TemporalAccumulator(TemporalSettings(gradient_keep=1e9, gradient_reset=2e9))
    a = renderer.render(seed=11, filtered=False, history=acc)
    b = renderer.render(seed=12, filtered=False, history=acc)
    assert "temporal" in b.timings_s
    real = b.buffers.M > 0
    mean = 0.5 * (a.buffers.E_dir_rv + b.buffers.E_dir_rv)
    np.testing.assert_allclose(b.filtered.E_dir_rv[real], mean[real], rtol=1e-5, atol=1e-7)
    assert not np.allclose(a.buffers.E_dir_rv, b.buffers.E_dir_rv)  # the frame keeps the tracer's own
