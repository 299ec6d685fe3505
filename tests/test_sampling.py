"""Interleaved stratified secondary samples, the filter's packed surfaces and colours, the
per-map direct band."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import flatland as fl
from mixray.backend import ensure_variant
from mixray.filter import (DirectBand, pack_shared_exponent, pack_surface, unit_scale, unpack_shared_exponent,
                           unpack_surface)


def _strata(n_samples: int, width: int, height: int, seed: int):
    ensure_variant()
    import drjit as dr
    import mitsuba as mi

    from mixray.tracer import SEED_SECONDARY, _rng, interleaved_strata

    lanes = width * height * n_samples
    lane = dr.arange(mi.UInt32, lanes)
    rng = _rng(lanes, seed, SEED_SECONDARY)
    u = interleaved_strata(lane // n_samples, lane % n_samples, n_samples, width, seed, rng)
    return [np.asarray(x).reshape(height, width, n_samples) for x in u]


def test_each_pixel_takes_every_stratum_once_and_a_tile_every_sub_stratum():
    s = 16
    u_env, u1, u2 = _strata(s, 8, 8, seed=3)
    assert np.all((u_env >= 0) & (u_env < 1))
    for y in range(8):
        for x in range(8):
            assert sorted(np.floor(u_env[y, x] * s).astype(int)) == list(range(s))
            cells = np.floor(u1[y, x] * 4).astype(int) * 4 + np.floor(u2[y, x] * 4).astype(int)
            assert sorted(cells) == list(range(s))  # 4 x 4 grid in (u1, u2)
    for ty in range(2):  # a 4 x 4 tile: 16 pixels x 16 strata = 256 distinct sub-strata
        for tx in range(2):
            tile = u_env[4 * ty: 4 * ty + 4, 4 * tx: 4 * tx + 4]
            assert len(np.unique(np.floor(tile * 16 * s).astype(int))) == 16 * s


def test_every_sample_is_uniform_over_seeds():
    """Unbiasedness needs each sample uniform on [0, 1) marginally: the per-pixel and per-tile
    rotations are random. 400 seeds into 8 bins: chi-square, 7 dof, p = 0.001 at 24.3."""
    draws = np.array([_strata(16, 4, 4, seed)[0][1, 2, 5] for seed in range(400)])
    counts = np.histogram(draws, bins=8, range=(0, 1))[0]
    chi2 = np.sum((counts - 50.0) ** 2 / 50.0)
    assert chi2 < 24.3, counts


def test_packed_surface_keeps_depth_to_fp16_and_normal_within_a_degree():
    """Depth as fp16 (round to nearest: relative 2^-11); the normal octahedral-mapped with 8
    bits per coordinate: half a step (1 / 255) in each coordinate turns the direction by
    less than a degree (the map stretches most near the folds; 0.93 degrees over these
    20000 directions, median 0.33), far inside the 20-degree tolerance and the glossy
    normal kernel (~4 degrees for n = 32); decoded unit length."""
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
    assert float(zero_depth[0]) == 0.0  # "no surface of this kind" survives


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


def test_direct_band_is_the_flatland_estimate_scaled():
    """DirectBand tabulates flatland.spectral_band over lambda's share of |kappa| + lambda;
    the estimate is homogeneous of degree 1, and the sign of kappa is the worse of the two."""
    power = np.array([1.0, 0.3, 0.2, 0.05, 0.02])  # SH power per degree, C_0 = 1
    band = DirectBand(power)
    env = np.concatenate([[1.0], power[1:] / 2])
    kappa, lam = 0.7, 1.3
    want = max(fl.spectral_band(s * kappa, s * kappa, lam, env) for s in (1, -1))
    ensure_variant()
    import mitsuba as mi

    got = np.asarray(band(mi.Float(kappa, 2 * kappa), mi.Float(lam, 2 * lam)))
    assert got[0] == pytest.approx(want, rel=0.03)  # the table's linear interpolation
    assert got[1] == pytest.approx(2 * got[0], rel=1e-5)
    assert band(mi.Float(2.0), mi.Float(0.0))[0] == pytest.approx(2.0 * band.unoccluded)
    flat = DirectBand(np.array([1.0, 0, 0, 0]))  # a furnace: nothing but the step and the cosine
    assert flat.unoccluded == 0 and flat.be == 0
