"""The tracer's sampling (render.tracer.sampling): interleaved stratified secondary samples,
and the BRDF sampler's density."""

from __future__ import annotations

import numpy as np

from mixray.backend import ensure_variant


def _strata(n_samples: int, width: int, height: int, seed: int):
    ensure_variant()
    import drjit as dr
    import mitsuba as mi

    from mixray.render.tracer.sampling import SEED_SECONDARY, interleaved_strata, rng_stream

    lanes = width * height * n_samples
    lane = dr.arange(mi.UInt32, lanes)
    rng = rng_stream(lane, seed, SEED_SECONDARY)
    u = interleaved_strata(lane // n_samples, lane % n_samples, n_samples, width, seed, rng)
    return [np.asarray(x).reshape(height, width, n_samples) for x in u]


def test_each_pixel_takes_every_stratum_once_and_a_tile_every_sub_stratum():
    """16 samples a pixel: u_env takes each of the 16 strata once, (u1, u2) each cell of a
    4 x 4 grid once, and a 4 x 4 pixel tile's 256 u_env values fall in 256 distinct
    sub-strata (what the filter averages over a tile is stratified 256 ways)."""
    s = 16
    u_env, u1, u2 = _strata(s, 8, 8, seed=3)
    assert np.all((u_env >= 0) & (u_env < 1))
    for y in range(8):
        for x in range(8):
            assert sorted(np.floor(u_env[y, x] * s).astype(int)) == list(range(s))
            cells = np.floor(u1[y, x] * 4).astype(int) * 4 + np.floor(u2[y, x] * 4).astype(int)
            assert sorted(cells) == list(range(s))
    for ty in range(2):
        for tx in range(2):
            tile = u_env[4 * ty : 4 * ty + 4, 4 * tx : 4 * tx + 4]
            assert len(np.unique(np.floor(tile * 16 * s).astype(int))) == 16 * s


def test_every_sample_is_uniform_over_seeds():
    """Unbiasedness needs each sample uniform on [0, 1) marginally: the per-pixel and per-tile
    rotations are random. One sample over 400 seeds into 8 bins: chi-square with 7 degrees of
    freedom, below its p = 0.001 point, 24.3."""
    draws = np.array([_strata(16, 4, 4, seed)[0][1, 2, 5] for seed in range(400)])
    counts = np.histogram(draws, bins=8, range=(0, 1))[0]
    chi2 = np.sum((counts - 50.0) ** 2 / 50.0)
    assert chi2 < 24.3, counts


def test_brdf_sampler_draws_with_the_pdf_it_reports():
    """sample_brdf's mixture (cosine hemisphere + Phong lobe of exponent 20 with probability
    0.75) draws with the pdf it reports: for each of its two densities f (the cosine's
    max(cos, 0) / pi, the lobe's (n + 1) / (2 pi) max(r . w, 0)^n), each integrating to 1,
    E[f / pdf] over its draws is 1, within 4 standard errors of 2^18 draws (f / pdf is
    bounded, by 4 and by 4 / 3); and brdf_pdf at the drawn directions is the pdf returned."""
    ensure_variant()
    import mitsuba as mi

    from mixray.render.tracer.sampling import brdf_pdf, rng_stream, sample_brdf

    n, exponent = 1 << 18, 20.0
    rng = rng_stream(mi.UInt32(np.arange(n, dtype=np.uint32)), 5, 1)
    normal = mi.Vector3f(0.0, 0.0, 1.0)
    wo = mi.Vector3f(0.6, 0.0, 0.8)
    wi, pdf, cos_theta = sample_brdf(wo, normal, exponent, 0.75, rng.next_float32(), rng.next_float32(), rng)
    w, pdf = np.array(wi, np.float64), np.array(pdf, np.float64)
    mirror = np.array([-0.6, 0.0, 0.8])
    for f in (np.maximum(w[2], 0) / np.pi, (exponent + 1) / (2 * np.pi) * np.maximum(mirror @ w, 0) ** exponent):
        x = f / pdf
        assert abs(x.mean() - 1) < 4 * x.std() / np.sqrt(n)
    assert np.allclose(np.array(brdf_pdf(wo, normal, wi, exponent, 0.75)), pdf, rtol=1e-5)
    assert np.allclose(np.array(cos_theta), w[2], atol=1e-6)
