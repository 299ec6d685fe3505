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
    assert r["input_bands"] == {"Be": 4.0, "Bf": 2.0, "Brho": 10.0}


@pytest.mark.parametrize("cfg", fl.random_configs(12, seed=123), ids=lambda c: f"k{c.kappa:+.2f}-n{c.exponent}")
def test_estimate_is_conservative(cfg):
    r = fl.analyse(cfg)
    assert not fl.is_violation(r, fl.window_band()), r


def test_band_rule():
    # A pure harmonic: all of its power at its frequency.
    assert fl.band_limit(np.array([0, 1, 2, 3]), np.array([5.0, 0, 0, 1])) == 3
    # 99 % rule: 1 % at frequency 3 is not needed.
    assert fl.band_limit(np.array([1, 3]), np.array([99.0, 1.0])) == 1
    assert fl.brho_phong(128) > fl.brho_phong(32) > fl.brho_phong(4)
