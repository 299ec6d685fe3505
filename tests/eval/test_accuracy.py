"""mixray eval (eval.accuracy): the equal-quality fit and the ground-truth data check."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import InputError
from mixray.eval.accuracy import scene_folder, time_to_reach

from ..helpers import REPO


def test_time_to_reach_follows_the_power_law():
    """On an exact 1/sqrt(t) curve the fit extrapolates exactly; a target on the curve gives
    its point's time; a target between two points (t = 0.12 s, between the 8- and 16-spp
    points at 0.08 and 0.16 s) gives the fitted 0.12 s, not the next measured step."""
    curve = [{"spp": s, "time_s": 0.01 * s, "rmse": 0.5 / np.sqrt(0.01 * s)} for s in (1, 2, 4, 8, 16, 32)]
    t, extrapolated = time_to_reach(curve, 0.5 / np.sqrt(10.0))
    assert extrapolated and t == pytest.approx(10.0, rel=1e-6)
    t, extrapolated = time_to_reach(curve, curve[3]["rmse"])
    assert not extrapolated and t == pytest.approx(curve[3]["time_s"])
    t, extrapolated = time_to_reach(curve, 0.5 / np.sqrt(0.12))
    assert not extrapolated and t == pytest.approx(0.12, rel=1e-6)


def test_scene_folder_checks_its_files_first(tmp_path):
    """scene_folder names the first missing file of a ground-truth scene and the --data
    option, before any work; the repository's scenes pass."""
    with pytest.raises(InputError) as err:
        scene_folder(str(tmp_path), "desk")
    assert err.value.file == str(tmp_path / "desk" / "scene.toml") and err.value.field == "--data"
    (tmp_path / "desk").mkdir()
    (tmp_path / "desk" / "scene.toml").write_text("")
    with pytest.raises(InputError, match="groundtruth.exr"):
        scene_folder(str(tmp_path), "desk")
    assert scene_folder(f"{REPO}/examples/groundtruth", "desk").endswith("desk")
