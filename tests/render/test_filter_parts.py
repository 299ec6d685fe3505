"""The filter's parts (render.filtering): packing of surfaces and colours, the fast
exponential, the pixel grid's box filter, reaches and coarse blocks, curvature, and the
per-map direct band."""

from __future__ import annotations

import numpy as np
import pytest

from mixray.backend import ensure_variant
from mixray.render.filtering.bands import DirectBand, curvature
from mixray.render.filtering.grid import PixelGrid
from mixray.render.filtering.packing import (
    fast_exp,
    pack_shared_exponent,
    pack_surface,
    unit_scale,
    unpack_shared_exponent,
    unpack_surface,
)
from mixray.render.filtering.passes import symmetric_reaches
from mixray.render.fourier import spectral_band


def test_packed_surface_keeps_depth_to_fp16_and_normal_within_a_degree():
    """Depth as fp16 (round to nearest: relative 2^-11); the normal octahedral-mapped with 8
    bits per coordinate: half a step (1 / 255) in each coordinate turns the direction by
    less than a degree (the map stretches most near the folds; 0.93 degrees over these
    20000 directions, median 0.33), far inside the 40-degree normal tolerance and the glossy
    normal kernel (~4 degrees for n = 32); decoded unit length; depth 0 ("no surface of
    this kind") survives."""
    ensure_variant()
    import mitsuba as mi

    rng = np.random.default_rng(0)
    n = rng.normal(size=(20000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    depth = rng.uniform(0.1, 20.0, 20000).astype(np.float32)
    back_depth, back = unpack_surface(pack_surface(mi.Float(depth), mi.Vector3f(n.T.astype(np.float32))))
    assert np.max(np.abs(np.asarray(back_depth) - depth) / depth) <= 2.0**-11
    back = np.stack([np.asarray(back[i]) for i in range(3)], -1)
    assert np.allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-6)
    angle = np.degrees(np.arccos(np.clip(np.sum(back * n, axis=1), -1, 1)))
    assert angle.max() < 1.0
    zero_depth, _ = unpack_surface(pack_surface(mi.Float([0.0]), mi.Vector3f([0.0], [0.0], [0.0])))
    assert float(zero_depth[0]) == 0.0


def test_shared_exponent_colour_within_2_to_the_minus_9_of_its_largest_channel():
    """Three 9-bit mantissas under one exponent: every channel within half a step of its
    value, i.e. 2^-9 of the pixel's largest channel (as rounding can carry the largest into
    the next exponent, 2^-9 (1 + 2^-9)), whatever the units: the scale is a power of two."""
    ensure_variant()
    import mitsuba as mi

    rng = np.random.default_rng(1)
    for unit in (1e-3, 1.0, 1e6):
        rgb = [(rng.uniform(0.0, 10, 5000) * rng.choice([1.0, 1e-3], 5000) * unit).astype(np.float32) for _ in range(3)]
        rgb[0][:3] = [0.0, 10 * unit, 1023.9 / 1024 * 8 * unit]  # zero; a carry into the next exponent
        scale = unit_scale([mi.Float(c) for c in rgb])
        assert np.log2(scale) == int(np.log2(scale))
        back = unpack_shared_exponent(pack_shared_exponent([mi.Float(c) for c in rgb], scale))
        top = np.max(rgb, axis=0).astype(np.float64)
        for x, y in zip(rgb, back):
            err = np.abs(np.asarray(y, np.float64) / scale - x)
            assert np.all(err <= 2.0**-9 * (1 + 2.0**-9) * top), unit
        assert float(np.asarray(back[0])[0]) == 0.0


def test_fast_exp_is_exp_to_its_error_bound():
    """The weights' exponential: relative error of its degree-4 polynomial (2.7e-6) plus the
    fp32 rounding of x log2(e) (of the constant and of the product: 2 |x| 2^-24 at most),
    and at most 2^-125 where 2^-126 underflows fp32's normals."""
    import drjit as dr
    import mitsuba as mi

    x = np.linspace(-87.0, 0.0, 100_001)
    got = np.asarray(fast_exp(mi.Float(x.astype(np.float32))), np.float64)
    want = np.exp(x.astype(np.float32).astype(np.float64))
    assert np.all(np.abs(got / want - 1) <= 2.7e-6 + 2 * np.abs(x) * 2.0**-24 + 2.0**-23)
    assert float(dr.max(fast_exp(mi.Float([-100.0, -1e30])))[0]) < 2.0**-125


@pytest.mark.parametrize("size", [5, 9])
def test_box_filter_is_the_mean_over_the_window(size):
    """PixelGrid.box against scipy's uniform filter (mode "nearest"): a prime size matches
    everywhere, a factored one (9 = 3 x 3 at stride 3) wherever its window is inside the
    image (at the border the stages clamp apart), to fp32 rounding (1e-6)."""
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
    src = np.stack([np.asarray(j) for j in sources], 1)
    assert src.max() < h * w
    back = np.asarray(back)
    assert all(p in src[back[p]] for p in range(h * w))
    rows, cols = np.divmod(np.arange(coarse.height * coarse.width), coarse.width)
    assert np.array_equal(src[:, 0], 2 * rows * w + 2 * cols)


def test_curvature_of_a_sphere_is_one_over_radius():
    """A sphere of radius 2 m seen as a depth map: |kappa| = 1 / r = 0.5 rad / m within 2 %
    away from the border (the normals are box-averaged and differenced over 8 pixels at
    stride 2; on a sphere both are exact to second order)."""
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


def test_direct_band_is_the_flatland_estimate_scaled():
    """DirectBand tabulates fourier.spectral_band over lambda's share of |kappa| + lambda
    (3 %: the table's linear interpolation); the estimate is homogeneous of degree 1 (1e-5),
    the sign of kappa is the worse of the two, an unoccluded pixel's band is |kappa| times
    the cosine-filtered map's, and a furnace has none."""
    power = np.array([1.0, 0.3, 0.2, 0.05, 0.02])  # SH power per degree, C_0 = 1
    band = DirectBand(power)
    env = np.concatenate([[1.0], power[1:] / 2])
    kappa, lam = 0.7, 1.3
    want = max(spectral_band(s * kappa, s * kappa, lam, env) for s in (1, -1))
    ensure_variant()
    import mitsuba as mi

    got = np.asarray(band(mi.Float(kappa, 2 * kappa), mi.Float(lam, 2 * lam)))
    assert got[0] == pytest.approx(want, rel=0.03)
    assert got[1] == pytest.approx(2 * got[0], rel=1e-5)
    assert band(mi.Float(2.0), mi.Float(0.0))[0] == pytest.approx(2.0 * band.unoccluded)
    flat = DirectBand(np.array([1.0, 0, 0, 0]))
    assert flat.unoccluded == 0 and flat.be == 0


def test_glossy_control_variate_cancels_the_environments_sampling_noise():
    """L_glossy = v L_free (a visible fraction v of the unoccluded lobe radiance, whatever
    noise L_free's environment samples carry): the estimate F(L) - beta (F(L_free) - E),
    beta = F(L) / F(L_free) clipped to [0, 1], is v E exactly (1e-6), E the expectation of
    L_free; and beta stops at 1 where L exceeds L_free (bounce light): F(L) - F(L_free) + E."""
    ensure_variant()
    import mitsuba as mi

    from mixray.render.filtering.stage import glossy_control_variate

    rng = np.random.default_rng(4)
    expected = rng.uniform(0.5, 2.0, (3, 1000))
    free = expected * rng.uniform(0.2, 3.0, (3, 1000))  # noisy around its expectation
    v = rng.uniform(0.0, 1.0, 1000)
    out = glossy_control_variate(
        [mi.Float(e) for e in expected], [mi.Float(v * f) for f in free], [mi.Float(f) for f in free]
    )
    assert np.allclose(np.array([np.asarray(c) for c in out]), v * expected, rtol=1e-5, atol=1e-6)
    brighter = glossy_control_variate(
        [mi.Float(e) for e in expected], [mi.Float(f + 1.0) for f in free], [mi.Float(f) for f in free]
    )
    assert np.allclose(np.array([np.asarray(c) for c in brighter]), expected + 1.0, rtol=1e-5)
