"""Sequence rendering (sequence.batch): Ray workers against serial rendering, per-frame
failure, resuming, frame ranges, faults (a dying worker, a full disk, every frame failing),
fusion off, the CLI's exit codes."""

from __future__ import annotations

import errno
import os
import shutil

import imageio.v3 as iio
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mixray
from mixray.eval.synthetic import plane_capture
from mixray.io.images import read_exr, write_exr
from mixray.render.camera import Intrinsics
from mixray.sequence import batch
from mixray.sequence.batch import SequenceOptions, render_sequence

from ..helpers import FLOOR_Y, pitched_pose

W, H = 32, 24
INTR = Intrinsics(20.0, 20.0, 15.5, 11.5)
FRAMES = 4
CUBE = (
    "\n".join(f"v {x} {y} {z}" for x in (-0.1, 0.1) for y in (FLOOR_Y - 0.2, FLOOR_Y) for z in (1.0, 1.2))
    + """
f 1 2 4 3
f 5 7 8 6
f 1 5 6 2
f 3 4 8 7
f 1 3 7 5
f 2 6 8 4
"""
)


@pytest.fixture(scope="module")
def plain_sequence(tmp_path_factory):
    """Four frames of a camera sliding sideways over a floor, with a cube on it: a plain
    folder (color/, depth/, poses.txt, camera.txt) and a scene file that fuses it."""
    root = tmp_path_factory.mktemp("seq")
    for sub in ("color", "depth"):
        (root / sub).mkdir()
    poses = []
    for i in range(FRAMES):
        pose = pitched_pose(50)
        pose[0, 3] = 0.05 * i
        cap = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], INTR, W, H, cam_to_world=pose)
        iio.imwrite(root / "color" / f"{i:03d}.png", np.full((H, W, 3), 110 + 10 * i, np.uint8))
        iio.imwrite(root / "depth" / f"{i:03d}.png", np.round(cap.depth_m * 5000).astype(np.uint16))
        q = Rotation.from_matrix(pose[:3, :3]).as_quat()
        poses.append(" ".join(f"{v:.9f}" for v in (*pose[:3, 3], *q)))
    (root / "poses.txt").write_text("# tx ty tz qx qy qz qw\n" + "\n".join(poses) + "\n")
    (root / "camera.txt").write_text(f"fx {INTR.fx}\nfy {INTR.fy}\ncx {INTR.cx}\ncy {INTR.cy}\ndepth_scale 5000\n")
    (root / "cube.obj").write_text(CUBE)
    write_exr(str(root / "env.exr"), {"": np.ones((8, 16, 3), np.float32)})
    (root / "scene.toml").write_text("""
[sequence]
path = "."
exposure = 1.0
fusion = true
[envmap]
path = "env.exr"
[[object]]
mesh = "cube.obj"
[[object.keyframe]]
frame = 1
[[object.keyframe]]
frame = 2
translate = [0.1, 0.0, 0.0]
[render]
aa = 2
secondary = 2
seed = 3
""")
    return root


def frames_of(out):
    folder = os.path.join(out, "frames")
    return {n: read_exr(os.path.join(folder, n)) for n in sorted(os.listdir(folder)) if n.endswith(".exr")}


def opts(**kw) -> SequenceOptions:
    """In this process, chunks of two frames with one frame of history before each (so the
    four frames make two chunks and the second re-renders frame 1 as warm-up)."""
    return SequenceOptions(**{"workers": 0, "progress": False, "chunk": 2, "warmup": 1, **kw})


def assert_same_frames(a: dict, b: dict, names=None):
    for name in names or a:
        for channel in a[name]:
            assert np.array_equal(a[name][channel], b[name][channel]), (name, channel)


@pytest.fixture(scope="module")
def serial_run(plain_sequence, tmp_path_factory):
    """The four frames rendered in this process (temporal reuse on): (report, frames by name)."""
    out = tmp_path_factory.mktemp("serial")
    report = render_sequence(str(plain_sequence / "scene.toml"), str(out), opts())
    return report, frames_of(out)


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance (two workers) for this module's Ray tests: starting it takes ~15 s."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.slow
def test_ray_workers_render_what_serial_renders(plain_sequence, serial_run, local_ray, tmp_path):
    """Two local Ray workers, one chunk each, render the four frames bit-identically to a
    serial run (same seeds, fused maps, histories from the same chunk grid), the frames
    differ from each other (none copied), the keyframed cube moves, and the video is
    written. Slow: Ray workers start and compile their kernels."""
    ray_run = render_sequence(str(plain_sequence / "scene.toml"), str(tmp_path), opts(workers=2))
    serial, a = serial_run
    assert serial["failed"] == [] and ray_run["failed"] == []
    assert ray_run["runner"] == "ray local, 2 workers"
    b = frames_of(tmp_path)
    assert sorted(a) == [f"frame_{i:06d}.exr" for i in range(FRAMES)] == sorted(b)
    assert_same_frames(a, b)
    assert not np.array_equal(a["frame_000000.exr"]["R"], a["frame_000001.exr"]["R"])
    assert os.path.getsize(tmp_path / "sequence.mp4") > 0


@pytest.mark.slow
def test_a_worker_that_dies_is_retried_then_its_frame_fails_alone(plain_sequence, serial_run, local_ray, tmp_path):
    """A worker killed on frame 2 once (os._exit, as a native crash): its chunk runs again and
    every frame equals the serial run's. Killed on every try: frame 2 fails with the cause,
    frame 3 is rendered (history restarted after 2, noted), nothing of frame 2 is left, and a
    re-run renders only frame 2, equal to the serial run's (its history is its chunk's)."""
    scene = str(plain_sequence / "scene.toml")
    marker = tmp_path / "died_once"

    def die_once(n, marker=str(marker)):
        if n == 2 and not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(1)

    once = render_sequence(scene, str(tmp_path / "once"), opts(workers=2, before_frame=die_once))
    assert once["failed"] == [] and marker.exists()
    assert_same_frames(serial_run[1], frames_of(tmp_path / "once"))

    def always(n):
        if n == 2:
            os._exit(1)

    out = tmp_path / "always"
    report = render_sequence(scene, str(out), opts(workers=2, before_frame=always))
    assert report["failed"] == [2]
    per = {r["number"]: r for r in report["per_frame"]}
    assert "worker died 2 times" in per[2]["error"], per[2]["error"]
    assert per[3]["status"] == "done" and per[3]["history_from"] == 3
    assert sorted(os.listdir(out / "frames")) == [f"frame_{i:06d}.{e}" for i in (0, 1, 3) for e in ("exr", "png")]
    again = render_sequence(scene, str(out), opts(workers=2))
    assert [r["status"] for r in again["per_frame"]] == ["skipped (finished before)"] * 2 + [
        "done",
        "skipped (finished before)",
    ]
    assert_same_frames(serial_run[1], frames_of(out), ["frame_000002.exr"])


def test_a_full_disk_fails_the_frame_and_a_rerun_renders_only_it(plain_sequence, serial_run, tmp_path, monkeypatch):
    """The driver's PNG write of frame 1 raises ENOSPC: frame 1 fails with that cause, no
    file of it (nor a staging folder) is left, the others are written with the video. Run
    again with room, only frame 1 is rendered, and it equals the serial run's."""
    real_write = batch.write_png

    def full(path, image):
        if "frame_000001" in path:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)
        real_write(path, image)

    monkeypatch.setattr(batch, "write_png", full)
    scene = str(plain_sequence / "scene.toml")
    report = render_sequence(scene, str(tmp_path), opts())
    assert report["failed"] == [1]
    assert "No space left on device" in report["per_frame"][1]["error"]
    assert sorted(os.listdir(tmp_path / "frames")) == [f"frame_{i:06d}.{e}" for i in (0, 2, 3) for e in ("exr", "png")]
    assert report["video"] and os.path.getsize(report["video"]) > 0
    monkeypatch.setattr(batch, "write_png", real_write)
    again = render_sequence(scene, str(tmp_path), opts())
    assert [r["status"] for r in again["per_frame"]].count("done") == 1 and again["per_frame"][1]["status"] == "done"
    assert_same_frames(serial_run[1], frames_of(tmp_path))


def test_every_frame_failing_is_reported_with_no_video_and_the_cli_exits_1(plain_sequence, tmp_path, monkeypatch):
    """Every frame raises in the renderer: all four are reported failed with the cause, no
    frame and no video are written, sequence_report.json is; `mixray render-seq` exits 1,
    0 once the frames render, and 2 on a scene without [sequence]."""
    from typer.testing import CliRunner

    from mixray.cli import app

    def broken(self, *args, **kwargs):
        raise RuntimeError("injected renderer failure")

    scene = str(plain_sequence / "scene.toml")
    with monkeypatch.context() as m:
        m.setattr(batch.Renderer, "render", broken)
        report = render_sequence(scene, str(tmp_path / "all"), opts())
        result = CliRunner().invoke(app, ["render-seq", scene, "--out", str(tmp_path / "cli"), "--workers", "0"])
    assert report["failed"] == list(range(FRAMES)) and report["video"] is None
    assert all("injected renderer failure" in r["error"] for r in report["per_frame"])
    assert os.listdir(tmp_path / "all" / "frames") == []
    assert os.path.isfile(tmp_path / "all" / "sequence_report.json")
    assert result.exit_code == 1, result.output
    ok = CliRunner().invoke(app, ["render-seq", scene, "--out", str(tmp_path / "cli"), "--workers", "0"])
    assert ok.exit_code == 0, ok.output
    bad = CliRunner().invoke(app, ["render-seq", str(plain_sequence / "cube.obj"), "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2


def test_corrupt_depth_fails_alone_and_resume_skips_finished(plain_sequence, tmp_path):
    """A corrupt depth image fails its frame alone, with an error naming the file; the others
    are written whole (nothing half-written), with the video. Repaired and run again, only
    that frame is rendered; the finished ones are skipped untouched. (Serial: the failure
    is found while fusing, before any worker; the Ray path is the test above.)"""
    broken = tmp_path / "broken"
    shutil.copytree(plain_sequence, broken)
    bad = broken / "depth" / "002.png"
    bad.write_bytes(b"\x89PNG not really")
    out = tmp_path / "out"
    report = render_sequence(str(broken / "scene.toml"), str(out), opts())
    assert report["failed"] == [2]
    error = report["per_frame"][2]["error"]
    assert str(bad) in error, error
    names = sorted(os.listdir(out / "frames"))
    assert names == [f"frame_{i:06d}.{e}" for i in (0, 1, 3) for e in ("exr", "png")]
    assert os.path.isfile(out / "sequence.mp4")
    stamps = {n: os.path.getmtime(out / "frames" / n) for n in names}
    shutil.copy(plain_sequence / "depth" / "002.png", bad)
    again = render_sequence(str(broken / "scene.toml"), str(out), opts())
    statuses = [r["status"] for r in again["per_frame"]]
    assert statuses == ["skipped (finished before)"] * 2 + ["done", "skipped (finished before)"]
    assert all(os.path.getmtime(out / "frames" / n) == t for n, t in stamps.items())


def test_fusion_off_uses_single_frame_maps(plain_sequence, tmp_path):
    """fusion = false: no fused map (report's fusion null, no fusion.png, no per-frame
    stats), every frame rendered from its own depth map."""
    scene = tmp_path / "scene.toml"
    scene.write_text(
        (plain_sequence / "scene.toml")
        .read_text()
        .replace("fusion = true", "fusion = false")
        .replace('path = "."', f'path = "{plain_sequence}"')
        .replace('"cube.obj"', f'"{plain_sequence / "cube.obj"}"')
        .replace('"env.exr"', f'"{plain_sequence / "env.exr"}"')
    )
    report = render_sequence(str(scene), str(tmp_path / "o"), opts())
    assert report["failed"] == [] and report["fusion"] is None
    assert all(not r["fusion"] for r in report["per_frame"])
    assert not os.path.exists(tmp_path / "o" / "fusion.png")


def test_frame_range_selects_and_validates(plain_sequence, tmp_path):
    """--frames "1:3" renders frames 1 and 2; a range selecting none is an InputError."""
    report = render_sequence(str(plain_sequence / "scene.toml"), str(tmp_path / "o"), opts(frames="1:3"))
    assert report["frames"] == [1, 2]
    with pytest.raises(mixray.InputError, match="selects no frame"):
        render_sequence(str(plain_sequence / "scene.toml"), str(tmp_path / "o"), opts(frames="7:9"))


def test_bench_times_a_fused_sequence_on_its_fused_mesh(plain_sequence):
    """``mixray bench`` on a fused [sequence] renders as render-seq does: hybrid traces the
    fused mesh (all its faces), and each new frame's surface is cast from the fused map."""
    from mixray.eval.bench import BenchSettings, run_bench
    from mixray.io.scene_file import load_scene

    path = str(plain_sequence / "scene.toml")
    scene = load_scene(path)
    fused, _ = batch.fuse(scene)
    _, surface, _ = batch.frame_surface(scene, 0, fused)
    settings = BenchSettings(repeats=1, modes=("hybrid", "screen"), peer=False, command_runs=0, memory=False)
    result = run_bench(path, settings)
    assert result["by_mode"]["hybrid"]["fused_mesh_triangles"] == len(surface.mesh.faces) > 0
    assert "fused_mesh_triangles" not in result["by_mode"]["screen"]
    assert result["new_frame_source"] == "sequence frames in turn, surfaces cast from the fused map"
