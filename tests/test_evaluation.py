"""eval-filter on a tiny synthetic scene: the filter must beat the noise it is given."""

from __future__ import annotations

import numpy as np

from mixray.capture import Intrinsics
from mixray.envmap import constant_environment
from mixray.evaluation import evaluate_scene
from mixray.scene import Scene
from mixray.synthetic import plane_capture
from mixray.tracer import TraceSettings
from mixray.virtual import Material, VirtualObject


def test_filtered_beats_unfiltered_on_a_shadowed_plane():
    intr = Intrinsics(40.0, 40.0, 24.0, 18.0)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 48, 36, color=(0.5, 0.5, 0.5))
    ball = VirtualObject({"type": "sphere", "center": [0.0, 0.0, 1.6], "radius": 0.15}, Material(albedo=(0.6, 0.6, 0.6)))
    scene = Scene(capture, constant_environment(), [ball], TraceSettings(aa=4, secondary=4))
    res = evaluate_scene(scene, reference_spp=512, repeats=1)
    # 32 frames of reference: its own error is rmse16 / sqrt(32), well below what we test.
    assert res["reference_noise_rmse"] < 0.2 * res["rmse_unfiltered16"]
    assert res["rmse_filtered16"] < 0.5 * res["rmse_unfiltered16"]  # > 4x the samples' worth
    assert res["equal_quality_spp"] > 64
    assert np.isfinite(res["rmse_oidn16"]) and res["filter_s_median"] > 0
