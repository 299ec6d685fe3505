"""The ``mixray`` command line: its help, its errors, and what ``render`` writes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import mixray
from mixray.cli import _parse_seeds, app

from .helpers import write_scene

COMMANDS = ["render", "render-seq", "demo", "bench", "eval", "eval-filter", "eval-seq", "flatland", "view"]


def invoke(args):
    """The CLI in this process, on a wide terminal (help text unwrapped)."""
    return CliRunner().invoke(app, args, env={"COLUMNS": "200", "TERM": "dumb"})


def test_help_lists_every_command():
    """``mixray --help`` lists the commands, and they are exactly the app's (a new command
    must join this list, and so the checks below)."""
    result = invoke(["--help"])
    assert result.exit_code == 0
    assert all(c in result.output for c in COMMANDS)
    assert sorted(typer.main.get_command(app).commands) == sorted(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help_with_example(command):
    """Each command's --help has an "Example: mixray <command> ..." line."""
    result = invoke([command, "--help"])
    assert result.exit_code == 0
    assert f"Example: mixray {command} " in result.output


def test_help_does_not_load_the_renderer():
    """``mixray --help`` imports neither Dr.Jit nor Mitsuba (the CLI imports a stage per
    command), which is what lets it answer in well under a second; in a fresh process, as
    the tests' own process has them loaded."""
    code = (
        "import sys; from typer.testing import CliRunner; from mixray.cli import app; "
        "r = CliRunner().invoke(app, ['--help']); assert r.exit_code == 0, r.output; "
        "print(sorted(m for m in ('drjit', 'mitsuba') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_eval_without_its_data_folder_exits_2_naming_the_missing_file(tmp_path):
    """``mixray eval --data /nonexistent`` stops before any work with exit code 2 and an error
    that names the first file it needs there (the desk scene's scene.toml), and writes no
    report."""
    report = tmp_path / "report"
    result = invoke(["eval", "--data", "/nonexistent", "--json", str(tmp_path / "e.json"), "--report", str(report)])
    assert result.exit_code == 2
    assert "/nonexistent/desk/scene.toml" in result.output and "--data" in result.output
    assert not report.exists() and not (tmp_path / "e.json").exists()


@pytest.mark.parametrize(
    "args, words",
    [
        (["eval", "--scenes", "desk,atlantis"], "atlantis"),
        (["eval-filter", "--scenes", "atlantis"], "atlantis"),
        (["eval-filter", "--seeds", "1-x"], "--seeds"),
    ],
)
def test_bad_options_exit_2_naming_them(args, words, tmp_path):
    """An unknown scene or a bad seed list exits with code 2 and names what is wrong."""
    result = invoke([*args, "--json", str(tmp_path / "x.json")])
    assert result.exit_code == 2 and words in result.output


def test_seed_lists():
    """--seeds: 'A', 'A-B' (inclusive) and 'A,B,...'."""
    assert _parse_seeds("3") == [3]
    assert _parse_seeds("1-3") == [1, 2, 3]
    assert _parse_seeds("0,5, 7") == [0, 5, 7]


def test_bad_input_leaves_no_output(tmp_path):
    """``render`` of a scene with a bad field exits with code 2, names the field, and leaves
    the output folder empty (or absent)."""
    path = write_scene(tmp_path, capture={"intrinsics": "[0.0, 20.0, 8.0, 6.0]"})
    out = tmp_path / "out"
    result = invoke(["render", str(path), "--out", str(out)])
    assert result.exit_code == 2
    assert "capture.intrinsics" in result.output
    assert not out.exists() or not any(out.iterdir())


def test_render_writes_every_output(tmp_path):
    """``render --outputs all`` writes exactly the documented files; filter.exr holds the bands and
    sigmas; report.json the seed, the stage timings and a description of every buffer in
    buffers.exr (which holds every buffer of the frame, object_id as uint32); the layers
    rebuild the composite (plate x matte x (1 - alpha) + the premultiplied virtual colour,
    1e-5); alpha is 1 - the real fraction, or 1 - M where the filter could not fill a kind
    the pooled fraction needs."""
    from mixray.io.images import read_exr
    from mixray.render.buffers import SPECS

    path = write_scene(tmp_path)
    out = tmp_path / "out"
    result = invoke(["render", str(path), "--out", str(out), "--seed", "3", "--outputs", "all"])
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "buffers.exr",
        "composite.exr",
        "composite.png",
        "filter.exr",
        "filter_sigma.png",
        "layers.exr",
        "report.json",
    ]
    aovs = read_exr(str(out / "filter.exr"))
    assert {"band_E_dir_rv", "sigma_px_E_dir_rv", "sigma_px_L_glossy"} <= set(aovs)
    report = json.loads((out / "report.json").read_text())
    assert report["seed"] == 3 and {"trace", "filter", "composite"} <= set(report["timings_s"])
    buffers = read_exr(str(out / "buffers.exr"))
    written = {k.split(".")[0] for k in buffers}
    assert written == {k for k, spec in SPECS.items() if not spec.optional}
    assert written <= set(report["buffers"])
    assert buffers["object_id"].dtype == np.uint32
    layers = read_exr(str(out / "layers.exr"))
    comp = read_exr(str(out / "composite.exr"))
    plate = mixray.load_scene(path).capture.color
    m = 1 - layers["virtual.A"][..., None]
    rebuilt = plate * np.stack([layers[f"matte.{c}"] for c in "RGB"], -1) * m + np.stack(
        [layers[f"virtual.{c}"] for c in "RGB"], -1
    )
    assert np.allclose(rebuilt, np.stack([comp[c] for c in "RGB"], -1), rtol=1e-5, atol=1e-6)
    alpha = layers["virtual.A"]
    assert (np.isclose(alpha, 1 - buffers["real_fraction"]) | np.isclose(alpha, 1 - buffers["M"])).all()


def test_bench_times_the_default_real_geometry_first():
    """`mixray bench`'s default modes are the bench's own, the default mode first (the JSON's
    top level is the first mode's, which the README reports as the default's)."""
    import inspect

    from mixray.cli import bench
    from mixray.eval.bench import DEFAULT_MODES
    from mixray.render.realgeometry import GeometrySettings, mode_label

    assert DEFAULT_MODES[0] == mode_label(GeometrySettings())
    assert len(set(DEFAULT_MODES)) == len(DEFAULT_MODES) == 3
    option = inspect.signature(bench).parameters["modes"].default
    assert option.default == ",".join(DEFAULT_MODES)
