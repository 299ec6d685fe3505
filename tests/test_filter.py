"""The axis-aligned filter: invariants with reasons."""

from __future__ import annotations

import os

import numpy as np
import pytest

from mixray import Renderer
from mixray.capture import Intrinsics
from mixray.envmap import constant_environment
from mixray.filter import AOV_BUFFERS, BUFFER_BANDS, PixelGrid, curvature, environment_band
from mixray.scene import Scene
from mixray.synthetic import plane_capture
from mixray.tracer import TraceSettings

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples", "desk")


@pytest.fixture(scope="module")
def plane_frame():
    """A fronto-parallel real plane under a white furnace: unoccluded and flat everywhere."""
    intr = Intrinsics(60.0, 60.0, 32.0, 24.0)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 64, 48)
    r = Renderer(Scene(capture, constant_environment(), [], TraceSettings(aa=4, secondary=4)))
    return r, r.render(seed=1, filtered=False)


def run_filter(r, buffers):
    """The renderer's filter as if its scene had a Phong material (n = 32): the test scenes
    have none, and the stage skips the glossy buffers of scenes without one."""
    import copy

    from mixray.flatland import brho_phong

    glossy = copy.copy(r.filter)
    glossy.lobe_bands = {32.0: brho_phong(32.0)}
    return glossy(buffers)


def test_constant_buffer_is_unchanged(plane_frame):
    r, f = plane_frame
    b = dict(f.buffers)
    for k in BUFFER_BANDS:
        b[k] = np.full_like(b[k], 0.37)
    out, aovs = run_filter(r, b)
    for k in ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv"):  # the real plane's buffers
        # Neighbours are read as shared-exponent colours: a grey one within 2^-9 relative
        # (half a step of its largest channel), plus fp32 sums.
        assert np.allclose(out[k], 0.37, rtol=2.0**-9 + 1e-6, atol=0), k
    assert set(aovs) == {f"band_{k}" for k in AOV_BUFFERS} | {f"sigma_px_{k}" for k in AOV_BUFFERS}


def test_smooth_region_mean_is_kept_and_noise_falls(plane_frame):
    r, f = plane_frame
    out, aovs = run_filter(r, f.buffers)
    e_in, e_out = f.buffers["E_dir_r"][..., 1], out["E_dir_r"][..., 1]
    # A normalised filter keeps the mean; borders see one-sided kernels, hence 1 %.
    assert abs(e_out.mean() / e_in.mean() - 1) < 0.01
    # Flat and unoccluded: band 0, the widest filter (the radius clamp), so the noise of
    # 16 samples falls by far more than the 4x that 16x the samples would give.
    assert np.all(aovs["band_E_dir_r"] == 0)
    assert e_out.std() < e_in.std() / 4


def test_nothing_leaks_across_the_real_virtual_boundary(plane_frame):
    r, f = plane_frame
    b = {k: v.copy() for k, v in f.buffers.items()}
    h, w = b["M"].shape
    virtual = np.zeros((h, w), bool)
    virtual[:, w // 2:] = True  # same plane, same normals: only the kind differs
    b["M"] = b["coverage"] = np.where(virtual, 0.0, 1.0).astype(np.float32)
    for suffix in ("r", "v"):  # both kinds' surfaces are the plane: only the kind differs
        b[f"position_{suffix}"], b[f"normal_{suffix}"] = b["position"], b["normal"]
    # L_glossy_free is 0 inside, so that L_glossy's control variate leaves it as it is.
    want = {k: 1.0 if kind == "real" else 0.0 if k == "L_glossy_free" else 5.0 for k, (_, _, kind) in BUFFER_BANDS.items()}
    for k, (_, _, kind) in BUFFER_BANDS.items():
        inside = ~virtual if kind == "real" else virtual
        b[k] = np.repeat(np.where(inside, want[k], 100.0).astype(np.float32)[..., None], 3, axis=2)
    out, _ = run_filter(r, b)
    for k in AOV_BUFFERS:
        kind = BUFFER_BANDS[k][2]
        inside = ~virtual if kind == "real" else virtual
        # Shared-exponent neighbours (2^-9 relative for grey); one leaking 100 would add far more.
        assert np.allclose(out[k][inside], want[k], rtol=2.0**-9 + 1e-6, atol=0), k


@pytest.mark.parametrize("with_sun", [False, True])
def test_a_kind_only_the_coverage_samples_saw_is_filled_from_its_neighbours(plane_frame, with_sun):
    """Either side of a real / virtual edge, a column whose primary samples all saw one kind
    while its coverage samples saw both: the other kind's values come from its neighbours
    (with a sun, its unfiltered part too) and the composite's M is the pooled coverage."""
    r, f = plane_frame
    b = {k: v.copy() for k, v in f.buffers.items()}
    h, w = b["M"].shape
    virtual = np.zeros((h, w), bool)
    virtual[:, w // 2:] = True
    b["M"] = np.where(virtual, 0.0, 1.0).astype(np.float32)
    b["coverage"] = b["M"].copy()
    b["coverage"][:, w // 2 - 1] = 0.75  # all primary samples real, a quarter of the rest virtual
    b["coverage"][:, w // 2] = 0.25
    for suffix in ("r", "v"):
        b[f"position_{suffix}"], b[f"normal_{suffix}"] = b["position"], b["normal"]
    want = {k: 1.0 if kind == "real" else 0.0 if k == "L_glossy_free" else 5.0 for k, (_, _, kind) in BUFFER_BANDS.items()}
    for k, (_, _, kind) in BUFFER_BANDS.items():
        inside = ~virtual if kind == "real" else virtual
        b[k] = np.repeat(np.where(inside, want[k], 0.0).astype(np.float32)[..., None], 3, axis=2)
    if with_sun:  # 40 % of each direct buffer from the sun
        from mixray.filter import SUN_BUFFERS

        for k, part in SUN_BUFFERS.items():
            b[part] = 0.4 * b[k]
    out, _ = run_filter(r, b)
    for k in AOV_BUFFERS:
        column = w // 2 if BUFFER_BANDS[k][2] == "real" else w // 2 - 1  # the kind it lacked
        assert np.allclose(out[k][:, column], want[k], rtol=2.0**-9 + 1e-6, atol=0), k
    assert np.array_equal(out["M"], b["coverage"])


def test_the_filter_reads_the_tracers_buffers_where_they_are(plane_frame):
    """``render`` hands the filter the tracer's Dr.Jit buffers; numpy copies of the same
    buffers give the same result, to the bit (the stage converts them first)."""
    r, f = plane_frame
    device = r.trace(r.trace_settings(seed=1))
    on_device, aovs_device = run_filter(r, device)
    from_host, aovs_host = run_filter(r, f.buffers)
    for k in AOV_BUFFERS:
        assert np.array_equal(on_device[k], from_host[k]), k
    assert all(np.array_equal(aovs_device[k], aovs_host[k]) for k in aovs_host)


@pytest.fixture(scope="module")
def odd_frame():
    """A 62 x 45 real plane (sides not multiples of the passes' blocks) with a virtual
    region of 20 x 15 pixels (the sparse kind) and noisy values in every buffer."""
    intr = Intrinsics(60.0, 60.0, 31.0, 22.5)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 62, 45)
    r = Renderer(Scene(capture, constant_environment(), [], TraceSettings(aa=4, secondary=4)))
    b = {k: v.copy() for k, v in r.render(seed=3, filtered=False).buffers.items()}
    virtual = np.zeros(b["M"].shape, bool)
    virtual[10:30, 35:50] = True
    b["M"] = b["coverage"] = np.where(virtual, 0.0, 1.0).astype(np.float32)
    for suffix in ("r", "v"):
        b[f"position_{suffix}"], b[f"normal_{suffix}"] = b["position"], b["normal"]
    rng = np.random.default_rng(7)
    for k in BUFFER_BANDS:
        b[k] = rng.uniform(0.5, 1.5, b[k].shape).astype(np.float32)
    return r, b


@pytest.mark.parametrize("setting, value", [("PASS_BLOCK", 1), ("DENSE_ABOVE", 0.0), ("DENSE_ABOVE", 1.0)])
def test_how_the_passes_are_laid_out_does_not_change_the_result(odd_frame, monkeypatch, capfd, setting, value):
    """The passes filter PASS_BLOCK pixels a lane; a kind on a small part of the image is
    filtered on a window around it and over the blocks holding its centres only (DENSE_ABOVE:
    0 turns both off, 1 makes every kind use them). Each pixel's weights and sums are the
    same, in the same order, either way, so the result must not move. Run in Dr.Jit's debug
    mode, which reports any gather or scatter out of its array's bounds (one such, placing
    the sparse kind's results, read past their end and crashed a later kernel)."""
    import drjit as dr

    import mixray.filter as filter_stage

    r, b = odd_frame
    dr.set_flag(dr.JitFlag.Debug, True)
    try:
        default, _ = run_filter(r, b)
        monkeypatch.setattr(filter_stage, setting, value)
        changed, _ = run_filter(r, b)
    finally:
        dr.set_flag(dr.JitFlag.Debug, False)
    assert "out-of-bounds" not in capfd.readouterr().err
    for k in AOV_BUFFERS:
        assert np.allclose(default[k], changed[k], rtol=1e-6, atol=0), k


def test_fast_exp_is_exp_to_its_error_bound():
    """The weights' exponential: relative error of its degree-4 polynomial (2.7e-6) plus the
    fp32 rounding of x log2(e) (of the constant and of the product: 2 |x| 2^-24 at most),
    and at most 2^-125 where 2^-126 underflows fp32's normals."""
    import drjit as dr
    import mitsuba as mi

    from mixray.filter import fast_exp

    x = np.linspace(-87.0, 0.0, 100_001)
    got = np.asarray(fast_exp(mi.Float(x.astype(np.float32))), np.float64)
    want = np.exp(x.astype(np.float32).astype(np.float64))
    assert np.all(np.abs(got / want - 1) <= 2.7e-6 + 2 * np.abs(x) * 2.0**-24 + 2.0**-23)
    assert float(dr.max(fast_exp(mi.Float([-100.0, -1e30])))[0]) < 2.0**-125


@pytest.mark.parametrize("size", [5, 9])
def test_box_filter_is_the_mean_over_the_window(size):
    """PixelGrid.box against scipy's uniform filter (mode "nearest"): a prime size matches
    everywhere, a factored one (9 = 3 x 3 at stride 3) wherever its window is inside the
    image (at the border the stages clamp apart), to fp32 rounding."""
    from scipy.ndimage import uniform_filter

    h, w = 40, 56
    grid = PixelGrid(h, w)
    a = np.random.default_rng(3).random((h, w)).astype(np.float32)
    got = grid.to_numpy(grid.box([grid.to_drjit(a)], size)[0])
    want = uniform_filter(a, size, mode="nearest")
    inner = (slice(None), slice(None)) if size == 5 else (slice(size, -size), slice(size, -size))
    assert np.allclose(got[inner], want[inner], atol=1e-6)


def test_symmetric_reach_is_the_shorter_unbroken_run():
    """PixelGrid.symmetric_reach against a count by hand: per pixel and axis, the fewer of
    the consecutive holding pixels on either side (up to the limit), the image's edge ending
    no run; ``symmetric_reaches`` on the rectangle around the gaps gives the same."""
    import mitsuba as mi

    from mixray.filter import symmetric_reaches

    h, w, limit = 23, 31, 4
    rng = np.random.default_rng(5)
    holds = np.ones((h, w), bool)
    holds[8:13, 10:16] = rng.random((5, 6)) < 0.3  # a ragged object
    grid = PixelGrid(h, w)
    flat = mi.Bool(holds.ravel())

    def run(y, x, dy, dx):
        n = 0
        while n < limit:
            y, x = y + dy, x + dx
            if 0 <= y < h and 0 <= x < w and not holds[y, x]:
                break
            n += 1
        return n

    for axis, (dy, dx) in enumerate([(0, 1), (1, 0)]):
        want = np.array([[min(run(y, x, dy, dx), run(y, x, -dy, -dx)) for x in range(w)] for y in range(h)])
        assert np.array_equal(np.asarray(grid.symmetric_reach(flat, axis, limit)).reshape(h, w), want)
        assert want.min() == 0 and (want < limit).mean() < 0.5  # the object cuts some runs, not most
        windowed = symmetric_reaches(grid, flat, limit, ~holds)[axis]
        assert np.array_equal(np.asarray(windowed).reshape(h, w), want)


def test_coarse_grid_blocks_cover_each_pixel_once():
    """PixelGrid.coarse on odd sides: each pixel's block (``back``) lists it among its
    sources, the first source is the block's top-left, and the sources stay in the image."""
    h, w = 7, 11
    coarse, sources, back = PixelGrid(h, w).coarse(2)
    assert (coarse.height, coarse.width) == (4, 6)
    src = np.stack([np.asarray(j) for j in sources], 1)  # coarse pixel x its block's pixels
    assert src.max() < h * w
    back = np.asarray(back)
    assert all(p in src[back[p]] for p in range(h * w))
    rows, cols = np.divmod(np.arange(coarse.height * coarse.width), coarse.width)
    assert np.array_equal(src[:, 0], 2 * rows * w + 2 * cols)


def test_curvature_of_a_sphere_is_one_over_radius():
    h = w = 64
    v, u = np.mgrid[0:h, 0:w]
    radius = 2.0
    x, y = (u - 32) * 0.01, (v - 32) * 0.01  # metres
    z = np.sqrt(radius**2 - x**2 - y**2)
    pos = np.stack([x, y, -z], -1).astype(np.float32)
    nrm = (pos / radius).astype(np.float32)
    grid = PixelGrid(h, w)
    kappa = grid.to_numpy(curvature(grid, grid.to_drjit(pos), grid.to_drjit(nrm), grid.to_drjit(np.ones((h, w))) > 0))
    assert np.allclose(kappa[16:48, 16:48], 1 / radius, rtol=0.02)


def test_environment_band_orders_soft_and_sharp_maps():
    h, w = 64, 128
    theta = (np.arange(h) + 0.5) / h * np.pi
    smooth = np.repeat((1 + 0.5 * np.cos(theta))[:, None, None], w, 1).repeat(3, 2).astype(np.float32)
    sun = np.full((h, w, 3), 0.1, np.float32)
    sun[10, 40] = 5000.0  # one very bright texel
    assert environment_band(smooth) <= 2
    assert environment_band(sun) > 20
    assert environment_band(np.ones((h, w, 3), np.float32)) == 0  # a furnace has no band


@pytest.mark.parametrize("kind", ["studio", "sun"])
def test_irradiance_map_is_the_tables_unoccluded_irradiance(kind):
    """D(n), which the direct buffers are demodulated by, against the table's sum at random
    normals. Bilinear interpolation on the 5.6-degree grid (h = pi / 32) errs by h^2 / 8 of
    the peak where D is smooth (0.12 % per axis) and by up to h / 4 of the peak next to a
    point source's terminator, where the clamped cosine has a kink (2.5 %)."""
    import mitsuba as mi

    from mixray.backend import ensure_variant
    from mixray.envmap import EnvSampler, IrradianceMap, constant_environment, load_environment

    ensure_variant()
    if kind == "studio":
        env = load_environment(os.path.join(EXAMPLES, "brown_photostudio_06_1k.hdr"))
    else:
        env = constant_environment((0.05, 0.05, 0.05), size=(64, 128))
        env.radiance[20, 30] = 5000.0
    table = EnvSampler(env).table(seed=3)
    d_map = IrradianceMap(table)
    rng = np.random.default_rng(7)
    n = rng.normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dirs, radiance, pdf = table.to_numpy()
    want = np.maximum(n @ dirs.T, 0) @ (radiance / pdf[:, None]) / table.size
    got = d_map(mi.Vector3f(n.T.astype(np.float32)))
    got = np.stack([np.asarray(got[i]) for i in range(3)], -1)
    tolerance = (0.003 if kind == "studio" else 0.03) * want.max()
    assert np.max(np.abs(got - want)) < tolerance


def test_glossy_map_is_the_lobe_filtered_environment():
    """n . V(r), the unoccluded glossy radiance the filter demodulates L_glossy by (the
    expectation of its control variate), for a Phong lobe of exponent n (standard deviation
    ~ 1 / sqrt(n) rad) and a normal n. Its errors: the midpoint quadrature over texels of
    size h (h^2 n / 24 per axis, relative) and the grid's bilinear lookup (h^2 n / 8). A
    furnace's first moment is r itself (n . V(r) = n . r for any normal); a real map's, the
    full-resolution sum."""
    import mitsuba as mi

    from mixray.backend import ensure_variant
    from mixray.envmap import GlossyMap, constant_environment, latlong_to_direction, load_environment

    ensure_variant()
    n = 32.0
    rng = np.random.default_rng(0)
    r = rng.normal(size=(60, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    normals = rng.normal(size=(60, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    probe, normal = (mi.Vector3f(x.T.astype(np.float32)) for x in (r, normals))

    def bound(h_map, h_grid=np.pi / 64):
        return 2 * h_map**2 * n / 24 + h_grid**2 * n / 8

    furnace = np.asarray(GlossyMap(constant_environment(size=(32, 64)), n).with_cosine(probe, normal)[0])
    assert np.max(np.abs(furnace - np.sum(normals * r, axis=1))) < bound(np.pi / 32)

    env = load_environment(os.path.join(EXAMPLES, "brown_photostudio_06_1k.hdr"), rotation=(10, 40, 0))
    got = GlossyMap(env, n).with_cosine(probe, normal)
    got = np.stack([np.asarray(got[i]) for i in range(3)], -1)
    h, w = env.radiance.shape[:2]
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    d = np.stack(latlong_to_direction(u.ravel(), v.ravel()), -1) @ np.asarray(env.env_to_world).T
    solid_angle = (np.sin(np.pi * v) * (np.pi / h) * (2 * np.pi / w)).ravel()
    lobe = np.maximum(r @ d.T, 0) ** n * (normals @ d.T)  # the lobe times the cosine with n (signed, as V's moment)
    want = lobe @ (env.radiance.reshape(-1, 3) * solid_angle[:, None]) * (n + 2) / (2 * np.pi)
    scale = (np.maximum(r @ d.T, 0) ** n @ (env.radiance.reshape(-1, 3) * solid_angle[:, None]) * (n + 2) / (2 * np.pi)).max()
    assert np.max(np.abs(got - want)) < bound(np.pi / 64) * scale
