"""Flatland band estimate: conservative on a fixed sample, and Fig. 2 reproduced."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import flatland as fl


def test_fig2_measured_band_matches_the_supplementary():
    r = fl.analyse(fl.FIG2)
    # Supplementary Fig. 2: true bandwidth ~3 (we read it as the 95 % band); estimate above it.
    assert 2.5 < r["measured_b95"] < 4.0
    assert r["estimate"] >= r["measured_b99"]
    # Tighter than the paper's eq. 17 (7) and than the support bound (9): amplitudes count.
    assert r["estimate"] < fl.PAPER_FIG2["estimate"] < r["support_bound"]
    assert r["input_bands"] == {"Be": 4.0, "Bf": 2.0, "Brho": 10.0}


@pytest.mark.parametrize("cfg", fl.random_configs(12, seed=123), ids=lambda c: f"k{c.kappa:+.2f}-n{c.exponent}")
def test_estimate_is_conservative(cfg):
    r = fl.analyse(cfg)
    assert not fl.is_violation(r, fl.window_band()), r


def test_spectral_band_of_lone_lines():
    """Eq. 4 with amplitudes: with lambda = 0 every term sits at Omega = kappa a - kappa c,
    so an environment of one harmonic a = 2 (diffuse: c = 0) puts all of E's non-DC power
    at 2 kappa, whatever the step and cosine harmonics that carry it."""
    env = np.array([1.0, 0.0, 0.04])  # DC and a = 2
    assert fl.spectral_band(0.5, 0.5, 0.0, env, fraction=0.5) == pytest.approx(1.0)
    # Homogeneous of degree 1 in (kappa, lambda).
    b1 = fl.spectral_band(0.3, 0.3, 0.8, env)
    assert fl.spectral_band(0.6, 0.6, 1.6, env) == pytest.approx(2 * b1)


def test_band_rule():
    # A pure harmonic: all of its power at its frequency.
    assert fl.band_limit(np.array([0, 1, 2, 3]), np.array([5.0, 0, 0, 1])) == 3
    # 99 % rule: 1 % at frequency 3 is not needed.
    assert fl.band_limit(np.array([1, 3]), np.array([99.0, 1.0])) == 1
    assert fl.brho_phong(128) > fl.brho_phong(32) > fl.brho_phong(4)
