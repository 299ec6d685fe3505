"""eval-filter (eval.filter_quality) on a small synthetic scene: its reference's noise and its
1024-spp baseline as the sample counts say, and a filter that beats the noise it is given.

Every composite error below is measured against a long reference L (128 frames of 16 spp,
seeds apart from all others), so the mean square error of a mean of n independent frames
is s1^2 (1 / n + 1 / 128), s1^2 the single 16-spp frame's (samples are averaged in the
buffers and composited once, so a mean of frames stays unbiased up to the ratio E_rv / E_r's
O(1 / n) bias, negligible here). s1^2 is measured from 64 single frames.

Tolerances: the relative standard error of one RMSE over the image is kappa / (2 sqrt(P)),
kappa = std(e^2) / mean(e^2) of its P per-pixel squared errors (measured on single frames,
whose errors are heavier-tailed than any mean's: conservative for those; ~5 % here, the
noise sitting in the shadow and on the ball); of a mean over many independent frames, the
spread of their values over sqrt(count). 4 of them, in quadrature for a ratio.
"""

from __future__ import annotations

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.filter_quality import evaluate_scene, mean_frames, rmse
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.environment import constant_environment
from mixray.render.materials import Material
from mixray.render.tracer import TraceSettings
from mixray.render.virtual import VirtualObject

LONG = 128  # frames of the long reference
REFERENCE_SPP = 512  # eval-filter's reference: 32 frames
SINGLES = 64  # single frames measuring s1, also grouped by 4


def shadowed_plane():
    intr = Intrinsics(40.0, 40.0, 24.0, 18.0)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 48, 36, color=(0.5, 0.5, 0.5))
    ball = VirtualObject.single(
        {"type": "sphere", "center": [0.0, 0.0, 1.6], "radius": 0.15}, Material(albedo=(0.6, 0.6, 0.6))
    )
    return Scene(capture, constant_environment(), [ball], TraceSettings(aa=4, secondary=4))


@pytest.fixture(scope="module")
def evaluated():
    """eval-filter's record (seeds 1 and 2, reference 512 spp), the long reference, the
    single frames' and the 4-frame means' mean square errors against it, and the relative
    standard error of one RMSE."""
    scene = shadowed_plane()
    res = evaluate_scene(scene, reference_spp=REFERENCE_SPP, repeats=1, seeds=(1, 2))
    renderer = Renderer(scene)
    long_ref, _ = mean_frames(renderer, range(5000, 5000 + LONG))
    seeds = range(7000, 7000 + SINGLES)
    singles = [mean_frames(renderer, [s])[0].astype(np.float64) - long_ref for s in seeds]
    mse1 = np.array([np.mean(e**2) for e in singles])
    mse4 = np.array([rmse(mean_frames(renderer, seeds[i : i + 4])[0], long_ref) ** 2 for i in range(0, SINGLES, 4)])
    e2 = [np.mean(e**2, axis=-1) for e in singles]  # per pixel
    rel = np.mean([x.std() / x.mean() for x in e2]) / (2 * np.sqrt(e2[0].size))  # kappa averaged over frames
    return res, long_ref, mse1, mse4, rel


def test_reference_noise_falls_as_one_over_sqrt_frames(evaluated):
    """mean_frames, which makes eval-filter's reference: the mean square error of 4-frame
    means is s1^2 (1 / 4 + 1 / 128), s1^2 from the single frames, within 4 standard errors
    of the two means (16 and 64 values) in quadrature (~10 % of the MSE: a 4-frame mean of
    correlated frames, or composites averaged instead of buffers, would be far off); and
    eval-filter's 32-frame reference has the RMSE s1 sqrt(1 / 32 + 1 / 128) within 4 of its
    relative standard errors. The reference noise the record reports, rmse_unfiltered16 /
    sqrt(32), is its expectation s1 sqrt((1 + 1 / 32) / 32) to the same tolerance (it is
    estimated from one frame)."""
    res, long_ref, mse1, mse4, rel = evaluated
    s1_sq = mse1.mean() / (1 + 1 / LONG)
    se1, se4 = mse1.std(ddof=1) / np.sqrt(mse1.size), mse4.std(ddof=1) / np.sqrt(mse4.size)
    predicted4 = s1_sq * (1 / 4 + 1 / LONG)
    tol4 = 4 * np.hypot(se4 / mse4.mean(), se1 / mse1.mean())
    assert tol4 < 0.2
    assert abs(mse4.mean() / predicted4 - 1) < tol4, (mse4.mean() / predicted4, tol4)
    n_ref = REFERENCE_SPP // 16
    ref_err = rmse(res["images"]["reference"], long_ref)
    assert abs(ref_err / np.sqrt(s1_sq * (1 / n_ref + 1 / LONG)) - 1) < 4 * rel
    expected_noise = np.sqrt(s1_sq * (1 + 1 / n_ref) / n_ref)
    assert abs(res["reference_noise_rmse"] / expected_noise - 1) < 4 * rel


def test_unfiltered1024_is_unfiltered16_over_sqrt64(evaluated):
    """Against eval-filter's reference (32 frames, its own noise included): rmse_unfiltered16
    = s sqrt(1 + 1/32) and rmse_unfiltered1024 = s sqrt(1/64 + 1/32), so their ratio is
    sqrt((1/64 + 1/32) / (1 + 1/32)) = 0.213 (not the 1/8 of a noise-free reference), within
    4 relative standard errors of each RMSE in quadrature (~28 %: a baseline of 16 frames,
    0.30, or one sharing the reference's noise would fail); the 64 frames are other seeds
    than those evaluated (1 and 2)."""
    res, _, _, _, rel = evaluated
    n_ref = REFERENCE_SPP // 16
    predicted = np.sqrt((1 / 64 + 1 / n_ref) / (1 + 1 / n_ref))
    tol = 4 * np.sqrt(2) * rel
    assert tol < 0.35
    assert abs(res["rmse_unfiltered1024"] / res["rmse_unfiltered16"] / predicted - 1) < tol
    assert res["unfiltered1024_seeds"] == [100, 163]


def test_filtered16_is_worth_more_than_64_unfiltered_spp(evaluated):
    """The filter's own error, its RMSE to the reference less the reference's noise in
    quadrature, is below s1 / 2: what 64 spp unfiltered would reach (16 spp x 4; measured
    ~0.2 s1). With two seeds the record gives each its filtered RMSE, both below half of
    unfiltered16's. OIDN, on the same 16-spp frame with its albedo and normal images, lowers
    the error too (below 3/4 of unfiltered16's; measured ~0.35): it is fed the right images."""
    res, _, mse1, _, _ = evaluated
    s1 = np.sqrt(mse1.mean() / (1 + 1 / LONG))
    own = np.sqrt(max(res["rmse_filtered16"] ** 2 - res["reference_noise_rmse"] ** 2, 0.0))
    assert own < 0.5 * s1
    assert res["equal_quality_spp"] > 64
    assert [r["seed"] for r in res["per_seed"]] == [1, 2]
    assert res["per_seed"][0]["rmse_filtered16"] == res["rmse_filtered16"]
    assert all(r["rmse_filtered16"] < 0.5 * res["rmse_unfiltered16"] for r in res["per_seed"])
    assert res["rmse_oidn16"] < 0.75 * res["rmse_unfiltered16"]
