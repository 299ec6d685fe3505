"""Interleaved stratified secondary samples, packed normals and fp16 values, the per-map
direct band."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import flatland as fl
from mixray.backend import ensure_variant
from mixray.filter import DirectBand, half_scale, pack_halves, pack_normals, unpack_half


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


def test_packed_normals_keep_direction_within_a_fifth_of_a_degree():
    ensure_variant()
    import mitsuba as mi

    from mixray.filter import unpack_normals

    rng = np.random.default_rng(0)
    n = rng.normal(size=(1000, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    back = unpack_normals(pack_normals(mi.Vector3f(n.T)))
    back = np.stack([np.asarray(back[i]) for i in range(3)], -1)
    cos = np.sum(back * n, axis=1) / np.linalg.norm(back, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.2


def test_packed_halves_round_to_nearest_fp16():
    """Two channels per word, each within fp16's rounding (relative 2^-11) of its value,
    whatever the units: the scale is a power of two, exact to apply and undo."""
    ensure_variant()
    import mitsuba as mi

    rng = np.random.default_rng(1)
    for unit in (1e-3, 1.0, 1e6):
        a, b, c = ((rng.uniform(0.01, 10, 5000) * unit).astype(np.float32) for _ in range(3))
        scale = half_scale([mi.Float(a), mi.Float(b), mi.Float(c)])
        assert np.log2(scale) == int(np.log2(scale))
        words = pack_halves([mi.Float(a), mi.Float(b), mi.Float(c)], [scale] * 3)
        assert len(words) == 2
        for x, word, high in ((a, words[0], False), (b, words[0], True), (c, words[1], False)):
            back = np.asarray(unpack_half(word, high), np.float64) / scale
            assert np.max(np.abs(back - x) / x) <= 2.0**-11, unit  # half an fp16 ulp


def test_direct_band_is_the_flatland_estimate_scaled():
    """DirectBand tabulates flatland.spectral_band over the angle of (|kappa|, lambda); the
    estimate is homogeneous of degree 1, and the sign of kappa is the worse of the two."""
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
