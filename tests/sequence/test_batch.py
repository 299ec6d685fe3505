"""Sequence rendering (sequence.batch): Ray workers against serial rendering, per-frame
failure, resuming, frame ranges."""

from __future__ import annotations

import os

import imageio.v3 as iio
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mixray
from mixray.eval.synthetic import plane_capture
from mixray.io.images import read_exr, write_exr
from mixray.render.camera import Intrinsics
from mixray.sequence.batch import render_sequence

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
[render]
aa = 2
secondary = 2
seed = 3
""")
    return root


def frames_of(out):
    folder = os.path.join(out, "frames")
    return {n: read_exr(os.path.join(folder, n)) for n in sorted(os.listdir(folder)) if n.endswith(".exr")}


@pytest.mark.slow
def test_ray_workers_render_what_serial_renders(plain_sequence, tmp_path):
    """Two local Ray workers render the four frames bit-identically to a serial run (same
    seeds, same fused maps, same kernels), the frames differ from each other (none copied),
    and the video is written. Slow: starting Ray takes ~15 s."""
    scene = str(plain_sequence / "scene.toml")
    serial = render_sequence(scene, str(tmp_path / "serial"), workers=0, progress=False)
    ray_run = render_sequence(scene, str(tmp_path / "ray"), workers=2, progress=False)
    assert serial["failed"] == [] and ray_run["failed"] == []
    assert ray_run["runner"] == "ray local, 2 workers"
    a, b = frames_of(tmp_path / "serial"), frames_of(tmp_path / "ray")
    assert sorted(a) == [f"frame_{i:06d}.exr" for i in range(FRAMES)] == sorted(b)
    for name in a:
        for channel in a[name]:
            assert np.array_equal(a[name][channel], b[name][channel]), (name, channel)
    assert not np.array_equal(a["frame_000000.exr"]["R"], a["frame_000001.exr"]["R"])
    assert os.path.getsize(tmp_path / "ray" / "sequence.mp4") > 0


def test_corrupt_depth_fails_alone_and_resume_skips_finished(plain_sequence, tmp_path):
    """A corrupt depth image fails its frame alone, with an error naming the file; the others
    are written whole (nothing half-written), with the video. Repaired and run again, only
    that frame is rendered; the finished ones are skipped untouched. (Serial: the failure
    is found while fusing, before any worker; the Ray path is the test above.)"""
    broken = tmp_path / "broken"
    os.system(f"cp -r {plain_sequence} {broken}")
    bad = broken / "depth" / "002.png"
    bad.write_bytes(b"\x89PNG not really")
    out = tmp_path / "out"
    report = render_sequence(str(broken / "scene.toml"), str(out), workers=0, progress=False)
    assert report["failed"] == [2]
    error = report["per_frame"][2]["error"]
    assert str(bad) in error, error
    names = sorted(os.listdir(out / "frames"))
    assert names == [f"frame_{i:06d}.{e}" for i in (0, 1, 3) for e in ("exr", "png")]
    assert os.path.isfile(out / "sequence.mp4")
    stamps = {n: os.path.getmtime(out / "frames" / n) for n in names}
    os.system(f"cp {plain_sequence / 'depth' / '002.png'} {bad}")
    again = render_sequence(str(broken / "scene.toml"), str(out), workers=0, progress=False)
    statuses = [r["status"] for r in again["per_frame"]]
    assert statuses == ["skipped (finished before)"] * 2 + ["done", "skipped (finished before)"]
    assert all(os.path.getmtime(out / "frames" / n) == t for n, t in stamps.items())


def test_frame_range_selects_and_validates(plain_sequence, tmp_path):
    """--frames "1:3" renders frames 1 and 2; a range selecting none is an InputError."""
    report = render_sequence(
        str(plain_sequence / "scene.toml"), str(tmp_path / "o"), frames="1:3", workers=0, progress=False
    )
    assert report["frames"] == [1, 2]
    with pytest.raises(mixray.InputError, match="selects no frame"):
        render_sequence(str(plain_sequence / "scene.toml"), str(tmp_path / "o"), frames="7:9", workers=0)
