"""TUM RGB-D sequences: association, trajectory interpolation, the bundled fr1_360 frames."""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mixray
from mixray.sequence import associate, load_tum_sequence, read_trajectory

FR1 = os.path.join(os.path.dirname(__file__), "..", "examples", "tum_fr1_360")


def test_association_is_nearest_one_to_one_within_tolerance():
    rgb = [0.000, 0.033, 0.066, 0.100, 0.500]
    depth = [0.004, 0.031, 0.037, 0.071, 0.300]
    pairs = associate(rgb, depth, max_difference=0.02)
    # 0.033 takes 0.031 (closer than 0.037); 0.100 has nothing within 20 ms; 0.500 neither.
    assert pairs == [(0, 0), (1, 1), (2, 3)]


def test_pose_at_a_row_timestamp_is_that_row_and_midpoints_slerp():
    traj = read_trajectory(os.path.join(FR1, "groundtruth.txt"))
    k = 1000
    m = traj.pose(float(traj.times[k]))
    assert np.allclose(m[:3, 3], traj.translations[k], atol=1e-9)
    assert np.allclose(m[:3, :3], Rotation.from_quat(traj.quaternions[k]).as_matrix(), atol=1e-9)
    t_mid = 0.5 * (traj.times[k] + traj.times[k + 1])
    r0, r1 = (Rotation.from_quat(traj.quaternions[i]) for i in (k, k + 1))
    r_mid = Rotation.from_matrix(traj.pose(float(t_mid))[:3, :3])
    # Spherical-linear: the midpoint lies half-way along the geodesic (to 1 micro-radian, the
    # precision of angles recovered from rotation matrices).
    assert np.isclose((r0.inv() * r_mid).magnitude(), 0.5 * (r0.inv() * r1).magnitude(), rtol=0, atol=1e-6)
    assert np.isclose((r_mid.inv() * r1).magnitude(), 0.5 * (r0.inv() * r1).magnitude(), rtol=0, atol=1e-6)
    assert np.allclose(traj.pose(float(t_mid))[:3, 3], 0.5 * (traj.translations[k] + traj.translations[k + 1]))


def test_bundled_fr1_frames_load_with_poses():
    frames = load_tum_sequence(FR1)
    assert len(frames) == 5
    traj = read_trajectory(os.path.join(FR1, "groundtruth.txt"))
    for f in frames:
        assert abs(f.timestamp - f.depth_timestamp) < 0.01  # colour-depth offsets 3.7-7.7 ms
        assert os.path.isfile(f.color_path) and os.path.isfile(f.depth_path)
        nearest = np.argmin(np.abs(traj.times - f.timestamp))
        # Mocap at 100 Hz: the interpolated pose is within 5 ms of a row; the camera moves
        # < 1 m/s here, so < 5 mm apart.
        assert np.linalg.norm(f.cam_to_world[:3, 3] - traj.translations[nearest]) < 0.005
        assert np.allclose(f.cam_to_world[:3, :3] @ f.cam_to_world[:3, :3].T, np.eye(3), atol=1e-9)


def test_rgb_and_depth_lists_are_associated(tmp_path):
    (tmp_path / "rgb.txt").write_text("# colour\n1.000 rgb/a.png\n1.033 rgb/b.png\n")
    (tmp_path / "depth.txt").write_text("1.004 depth/a.png\n1.030 depth/b.png\n")
    for p in ("rgb/a.png", "rgb/b.png", "depth/a.png", "depth/b.png"):
        (tmp_path / p).parent.mkdir(exist_ok=True)
        (tmp_path / p).write_bytes(b"")
    frames = load_tum_sequence(str(tmp_path))
    assert [os.path.basename(f.depth_path) for f in frames] == ["a.png", "b.png"]
    assert frames[0].cam_to_world is None  # no groundtruth.txt


def test_bad_inputs_name_file_and_line(tmp_path):
    (tmp_path / "groundtruth.txt").write_text("1.0 0 0 0 0 0 0 1\n1.1 0 0 0\n")
    with pytest.raises(mixray.InputError) as err:
        read_trajectory(str(tmp_path / "groundtruth.txt"))
    assert "groundtruth.txt" in str(err.value) and "line 2" in str(err.value)
    traj = read_trajectory(os.path.join(FR1, "groundtruth.txt"))
    with pytest.raises(mixray.InputError, match="outside the trajectory"):
        traj.pose(float(traj.times[-1]) + 10)
