"""The bench's plumbing (eval.bench, bench_process, bench_scaling) and ``render --outputs``:
what is captured, counted, copied and written; no timing is asserted."""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from mixray.cli import app
from mixray.eval.bench import frame_rays, raw_ray_rates
from mixray.eval.bench_process import PERTURBED_PIXELS, run_child, unseen_copy
from mixray.eval.bench_scaling import _slope, sphere_mesh
from mixray.render.outputs import ALL_OUTPUTS, DEFAULT_OUTPUTS, parse_outputs

from ..helpers import SCENE_H, SCENE_W, write_scene


def invoke(args):
    return CliRunner().invoke(app, args, env={"COLUMNS": "200", "TERM": "dumb"})


@pytest.fixture(scope="module")
def small_renderer(tmp_path_factory):
    from mixray.io.scene_file import load_scene
    from mixray.render.pipeline import Renderer

    # A triangle filling the view's centre, 0.5 m away in front of the 1 m plate.
    mesh = "v -0.3 -0.3 0\nv 0.3 -0.3 0\nv 0 0.3 0\nf 1 2 3\n"
    return Renderer(load_scene(write_scene(tmp_path_factory.mktemp("bench"), mesh_text=mesh)))


def test_frame_rays_counts_every_primary_ray_and_replays_them(small_renderer):
    """The closest-hit rays include the primary pass's one ray per pixel and primary sample
    (aa = 1 here: W x H, all cast); capturing twice gives the same counts (the seed fixes the
    rays); Mitsuba's replay of the captured closest-hit rays finds as many hits as the
    tracer's own casts of the same arrays; the instrumentation is removed afterwards."""
    import drjit as dr

    rays = frame_rays(small_renderer)
    assert rays.closest_rays >= SCENE_W * SCENE_H
    assert rays.shadow_rays > 0 and rays.seconds > 0
    again = frame_rays(small_renderer)
    assert (again.shadow_rays, again.closest_rays) == (rays.shadow_rays, rays.closest_rays)
    virtual = small_renderer.virtual
    assert "intersect" not in vars(virtual) and "hit_distance" not in vars(virtual)
    scene = virtual.scene
    replay = sum(int(dr.count(scene.ray_intersect_preliminary(r, active=a).is_valid())[0]) for r, a in rays.closest)
    ours = sum(int(dr.count(virtual.intersect(r, a).is_valid())[0]) for r, a in rays.closest)
    assert replay == ours > 0  # the triangle covers the view's centre
    rates = raw_ray_rates(small_renderer, rays, repeats=1)
    assert rates["raw_ray_test_per_s"] > 0 and rates["raw_ray_intersect_per_s"] > 0


def test_unseen_copies_differ_from_the_capture_by_one_step_at_the_perturbed_pixels(tmp_path):
    """Each copy's colour image differs from the original by exactly one 8-bit step at
    PERTURBED_PIXELS values (so its hash differs), copies with another k differ from each
    other, and the copied scene file loads."""
    import imageio.v3 as iio

    from mixray.io.scene_file import load_scene

    (tmp_path / "scene").mkdir()
    scene = write_scene(tmp_path / "scene")
    a, b = (unseen_copy(str(scene), str(tmp_path / "copies"), k) for k in (0, 1))
    original = iio.imread(tmp_path / "scene" / "rgb.png").astype(int)
    for copy in (a, b):
        diff = np.abs(iio.imread(copy.replace("scene.toml", "rgb.png")).astype(int) - original)
        assert diff.max() == 1 and int(diff.sum()) == PERTURBED_PIXELS
        assert load_scene(copy).capture.shape == (SCENE_H, SCENE_W)
    digests = {hashlib.sha256(open(p.replace("scene.toml", "rgb.png"), "rb").read()).hexdigest() for p in (a, b)}
    assert len(digests) == 2
    with pytest.raises(ValueError, match="outside the scene's folder"):
        unseen_copy(str(scene), str(tmp_path / "scene" / "copies"), 2)


def test_unseen_copy_refuses_a_colour_outside_the_scene_folder(tmp_path):
    """A capture that is not a copyable image inside the scene's folder is a ValueError."""
    scene = write_scene(tmp_path, capture={"color": '"../rgb.png"'})
    with pytest.raises(ValueError, match="inside the scene's folder"):
        unseen_copy(str(scene), str(tmp_path / "copies"), 0)


def test_a_childs_peak_memory_is_its_own_not_its_parents():
    """A child that touches 400 MiB reports a peak above 0.39 GiB (resident: the pages are
    written) and below 0.9 GiB (the interpreter and NumPy add ~50 MiB), while this process
    holds 1 GiB, which getrusage's ru_maxrss of the child would include; a failing child's
    error names its exit code and its last stderr line."""
    held = np.ones(2**30, np.uint8)
    code = (
        "import numpy as np; from mixray.eval.bench_process import own_peak_rss_gib; "
        "a = np.ones(400 * 2**20, np.uint8); print(own_peak_rss_gib())"
    )
    run = run_child([sys.executable, "-c", code])
    assert run.error() is None
    assert 400 / 1024 < float(run.stdout) < 0.9
    del held
    bad = run_child([sys.executable, "-c", "import sys; sys.exit('no such scene')"])
    assert bad.error() == "exit code 1: no such scene"


def test_fitted_exponent_and_sphere_triangles(tmp_path):
    """The log-log slope of y = 3 x^0.5 is 0.5 (to rounding), None under two points or for
    failed sizes; an icosphere of s subdivisions has 20 x 4^s triangles."""
    x = [1e3, 1e4, 1e5]
    assert _slope(x, [3 * v**0.5 for v in x]) == pytest.approx(0.5, abs=1e-9)
    assert _slope([1e3, 1e4], [1.0, None]) is None
    assert [sphere_mesh(str(tmp_path / f"s{s}.ply"), s) for s in (1, 2)] == [80, 320]


def test_parse_outputs():
    """Names keep ALL_OUTPUTS' order and drop repeats; 'default' and 'all' expand; an unknown
    name is a ValueError naming it."""
    assert parse_outputs("report.json, composite.png,report.json") == ("composite.png", "report.json")
    assert parse_outputs("default") == DEFAULT_OUTPUTS
    assert parse_outputs("all,composite.png") == ALL_OUTPUTS
    with pytest.raises(ValueError, match="'composite.jpg'"):
        parse_outputs("composite.jpg")


def test_render_writes_only_the_outputs_asked_for(tmp_path):
    """``render --outputs composite.png,report.json`` writes those two (report.json lists
    them); the default writes DEFAULT_OUTPUTS; a bad name exits 2 before any work, leaving no
    output folder."""
    scene = write_scene(tmp_path)
    out = tmp_path / "out"
    result = invoke(["render", str(scene), "--out", str(out), "--outputs", "composite.png,report.json"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["composite.png", "report.json"]
    assert json.loads((out / "report.json").read_text())["files"] == ["composite.png", "report.json"]
    result = invoke(["render", str(scene), "--out", str(tmp_path / "default")])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "default").iterdir()) == sorted(DEFAULT_OUTPUTS)
    bad = invoke(["render", str(scene), "--out", str(tmp_path / "bad"), "--outputs", "everything"])
    assert bad.exit_code == 2 and "--outputs" in bad.output and not (tmp_path / "bad").exists()


def test_bench_refuses_an_unknown_mode(tmp_path):
    result = invoke(["bench", "--modes", "screen,fused", "--json", str(tmp_path / "b.json")])
    assert result.exit_code == 2 and "--modes" in result.output and not (tmp_path / "b.json").exists()
