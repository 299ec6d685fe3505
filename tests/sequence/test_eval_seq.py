"""mixray eval-seq's measures (eval.sequence_eval): the noise-corrected RMSE, the recovery
count, the camera path, the cache check and the cache's agreement with the frames."""

from __future__ import annotations

import numpy as np
import pytest

import mixray
from mixray.eval import sequence_eval as se
from mixray.eval.filter_quality import corrected_rmse


def test_corrected_rmse_removes_the_references_own_noise():
    """An image off by a known 0.01 against a reference whose two halves carry independent
    noise of 0.02 each (0.0141 in their mean): the plain RMSE reads ~0.0173, the corrected
    one 0.01 within 2 % (1e6 values: the variance estimate's relative error ~0.3 %)."""
    rng = np.random.default_rng(0)
    truth = rng.random((1000, 1000)).astype(np.float64)
    a, b = (truth + 0.02 * rng.standard_normal(truth.shape) for _ in range(2))
    image = truth + 0.01 * rng.choice([-1.0, 1.0], truth.shape)
    ref = (a + b) / 2
    assert np.sqrt(np.mean((image - ref) ** 2)) == pytest.approx(np.sqrt(0.01**2 + 0.02**2 / 2), rel=0.02)
    assert corrected_rmse(image - ref, a - b) == pytest.approx(0.01, rel=0.02)


def test_recovery_counts_frames_until_within_ten_percent_of_the_steady_ratio():
    """Steady 0.7 over the four frames before the jump at 16; 1.0, 0.9, 0.78, 0.76: back
    within 10 % (0.77) three frames after the jump; never back: None."""
    series = [0.9] * 12 + [0.7] * 4 + [1.0, 0.9, 0.78, 0.76, 0.7]
    assert se.recovery_frames(series) == 3
    assert se.recovery_frames([0.7] * 16 + [1.0] * 5) is None


def test_the_camera_path_slides_and_turns():
    """24 rigid poses, x from -6 to +6 cm, yaw from -2 to +2 degrees about world y."""
    poses = se.camera_path()
    assert len(poses) == se.FRAMES >= 24
    assert poses[0][0, 3] == pytest.approx(-0.06) and poses[-1][0, 3] == pytest.approx(0.06)
    for p in poses:
        np.testing.assert_allclose(p[:3, :3] @ p[:3, :3].T, np.eye(3), atol=1e-12)
    turn = poses[-1][:3, :3] @ poses[0][:3, :3].T
    assert np.degrees(np.arccos((np.trace(turn) - 1) / 2)) == pytest.approx(4.0, abs=1e-6)


def test_a_missing_cache_is_an_input_error_naming_the_file(tmp_path):
    with pytest.raises(mixray.InputError, match="build_eval_seq.py") as err:
        se.check_data(str(tmp_path))
    assert err.value.field == "--data" and err.value.file.endswith("scene.toml")


def test_a_frame_rendered_as_eval_seq_renders_it_matches_the_cached_reference():
    """Frame 0 of the synthetic sequence at 16 spp (filtered, eval-seq's own seed) against the
    cache's converged reference of it: within 0.009 RMSE, the sequence's mean being 0.006 at
    the last build (docs/eval_seq.json). A cache rendered with other settings than the frames
    (the default real geometry, planes on, since it moved) reads 0.021."""
    import os
    from dataclasses import replace

    from mixray.render.pipeline import Renderer

    folder = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "eval_seq")
    scene = se.load_cached_scene(os.path.join(folder, se.SCENE_FILE))
    cached = se.frame_path(os.path.join(folder, "synthetic"), 0)
    truth = se.TruthScene(scene)
    capture = se.synthetic_capture(truth, se.read_rgb(cached, "plate"), se.camera_path()[0])
    renderer = Renderer(replace(scene, capture=capture))
    se.place_objects(renderer, 0)
    frame = renderer.render(seed=se.SEED).composite
    a, b = (se.read_rgb(cached, f"reference_{h}") for h in "ab")
    assert corrected_rmse(frame - (a + b) / 2, a - b) < 0.009
