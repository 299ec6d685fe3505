"""Flatland band estimate (analysis.flatland): the supplementary's Fig. 2 reproduced, and the
estimate against the measured band over random set-ups from many seeds."""

from __future__ import annotations

import numpy as np
import pytest

from mixray.analysis import flatland as fl


def test_fig2_measured_band_matches_the_supplementary():
    """The Fig. 2 set-up (docs/fourier.md; its environment is seed 2): the measured 95 % band
    is the paper's "true bandwidth ~3" (2.5-4: measured 3.36), our estimate is above the
    measured 99 % band and tighter than the paper's eq. 17 (7), which is tighter than the
    support bound (9): amplitudes count. The input bands are those of the rule: Be 4, Bf 2,
    Brho 10."""
    r = fl.analyse(fl.FIG2)
    assert 2.5 < r["measured_b95"] < 4.0
    assert r["estimate"] >= r["measured_b99"]
    assert r["estimate"] < fl.PAPER_FIG2["estimate"] < r["support_bound"]
    assert r["input_bands"] == {"Be": 4.0, "Bf": 2.0, "Brho": 10.0}


def _weak_spot(config: dict) -> bool:
    """Where the spectral estimate is known to fall short (docs/fourier.md: seed 1's two
    violations in 300): a narrow lobe (n > 50) with |kappa| and lambda below 0.1, whose
    coherent harmonics add in amplitude as the edge crosses the lobe."""
    return (
        config["exponent"] is not None
        and config["exponent"] > 50
        and abs(config["kappa"]) < 0.1
        and config["lambda"] < 0.1
    )


@pytest.mark.parametrize(
    "seeds",
    [
        range(1000, 1010),
        pytest.param(range(1010, 1060), marks=pytest.mark.slow),
    ],
    ids=["10-seeds", "50-seeds"],
)
def test_estimate_is_conservative_over_many_seeds(seeds):
    """Two set-ups (one diffuse, one glossy) from each of many seeds of random_configs, not
    one chosen sample. The support bound is the guarantee: no measured 99 % band exceeds it
    (plus the observation window's own band, which any measured band includes). The
    spectral estimate: no violation outside its documented weak spot, and at most 2 in it
    (the documented rate is 2 in 800, 0.3 expected in 120 set-ups; 3 or more would have
    probability < 0.4 % at that rate). It must also stay a working band, not a trivial
    bound: its median ratio to the measured band within 1.2-3 (the 500-set-up sweep: 1.81)."""
    window = fl.window_band()
    results = [fl.analyse(cfg) for s in seeds for cfg in fl.random_configs(2, seed=s)]
    assert sum(r["config"]["exponent"] is not None for r in results) == len(results) // 2
    assert not [r["config"] for r in results if r["support_bound"] + window < r["measured_b99"]]
    violations = [r["config"] for r in results if fl.is_violation(r, window)]
    assert all(_weak_spot(c) for c in violations), violations
    assert len(violations) <= 2, violations
    ratio = np.median([r["estimate"] / r["measured_b99"] for r in results])
    assert 1.2 < ratio < 3.0, ratio
