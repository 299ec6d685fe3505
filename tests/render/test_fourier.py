"""The Fourier band rules (render.fourier) shared by the filter and the flatland analysis."""

from __future__ import annotations

import numpy as np
import pytest

from mixray.render import fourier


def test_band_rule():
    """band_limit: a pure harmonic has all its non-DC power at its frequency (3); by the
    99 % rule, 1 % of the power at frequency 3 is not needed (band 1). Brho grows with the
    Phong exponent (a sharper lobe has higher harmonics)."""
    assert fourier.band_limit(np.array([0, 1, 2, 3]), np.array([5.0, 0, 0, 1])) == 3
    assert fourier.band_limit(np.array([1, 3]), np.array([99.0, 1.0])) == 1
    assert fourier.brho_phong(128) > fourier.brho_phong(32) > fourier.brho_phong(4)


def test_harmonic_power_of_a_cosine():
    """harmonic_power of cos(k theta) on theta_grid: |c_k|^2 = 1/4 at k, nothing elsewhere
    (to fp64 rounding), as f = sum_k c_k e^{ik theta}."""
    p = fourier.harmonic_power(np.cos(3 * fourier.theta_grid()), 8)
    assert p[3] == pytest.approx(0.25, abs=1e-12)
    assert np.delete(p, 3).max() < 1e-20


def test_spectral_band_of_lone_lines():
    """Eq. 4 with amplitudes: with lambda = 0 every term sits at Omega = kappa a - kappa c, so
    an environment of one harmonic a = 2 (diffuse: c = 0) puts all of E's non-DC power at
    2 kappa (= 1 for kappa = 0.5), whatever the step and cosine harmonics that carry it. The
    estimate is homogeneous of degree 1 in (kappa, lambda)."""
    env = np.array([1.0, 0.0, 0.04])  # DC and a = 2
    assert fourier.spectral_band(0.5, 0.5, 0.0, env, fraction=0.5) == pytest.approx(1.0)
    b1 = fourier.spectral_band(0.3, 0.3, 0.8, env)
    assert fourier.spectral_band(0.6, 0.6, 1.6, env) == pytest.approx(2 * b1)
