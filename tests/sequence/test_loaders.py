"""TUM RGB-D sequences (sequence.loaders): association, trajectory interpolation, the bundled
fr1_360 frames and their poses."""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mixray
from mixray.sequence.loaders import TUM_INTRINSICS, associate, load_tum_sequence, read_trajectory

from ..helpers import FR1


def test_association_is_nearest_one_to_one_within_tolerance():
    """Nearest timestamps, one to one, within 20 ms: 0.033 takes 0.031 (closer than 0.037);
    0.100 has nothing within 20 ms; 0.500 neither."""
    rgb = [0.000, 0.033, 0.066, 0.100, 0.500]
    depth = [0.004, 0.031, 0.037, 0.071, 0.300]
    pairs = associate(rgb, depth, max_difference=0.02)
    assert pairs == [(0, 0), (1, 1), (2, 3)]


def test_pose_at_a_row_timestamp_is_that_row_and_midpoints_slerp():
    """At a row's timestamp the pose is that row (1e-9); half-way between two rows the
    rotation is half-way along the geodesic (1 micro-radian, the precision of angles
    recovered from rotation matrices) and the translation the midpoint."""
    traj = read_trajectory(os.path.join(FR1, "groundtruth.txt"))
    k = 1000
    m = traj.pose(float(traj.times[k]))
    assert np.allclose(m[:3, 3], traj.translations[k], atol=1e-9)
    assert np.allclose(m[:3, :3], Rotation.from_quat(traj.quaternions[k]).as_matrix(), atol=1e-9)
    t_mid = 0.5 * (traj.times[k] + traj.times[k + 1])
    r0, r1 = (Rotation.from_quat(traj.quaternions[i]) for i in (k, k + 1))
    r_mid = Rotation.from_matrix(traj.pose(float(t_mid))[:3, :3])
    assert np.isclose((r0.inv() * r_mid).magnitude(), 0.5 * (r0.inv() * r1).magnitude(), rtol=0, atol=1e-6)
    assert np.isclose((r_mid.inv() * r1).magnitude(), 0.5 * (r0.inv() * r1).magnitude(), rtol=0, atol=1e-6)
    assert np.allclose(traj.pose(float(t_mid))[:3, 3], 0.5 * (traj.translations[k] + traj.translations[k + 1]))


def test_bundled_fr1_frames_load_with_poses():
    """The five bundled frames: colour and depth within 10 ms of each other (offsets
    3.7-7.7 ms), files present, interpolated poses within 5 mm of the nearest mocap row (100
    Hz: within 5 ms of a row, the camera moves < 1 m/s), rotations orthonormal."""
    frames = load_tum_sequence(FR1)
    assert len(frames) == 5
    traj = read_trajectory(os.path.join(FR1, "groundtruth.txt"))
    for f in frames:
        assert abs(f.timestamp - f.depth_timestamp) < 0.01
        assert os.path.isfile(f.color_path) and os.path.isfile(f.depth_path)
        nearest = np.argmin(np.abs(traj.times - f.timestamp))
        assert np.linalg.norm(f.cam_to_world[:3, 3] - traj.translations[nearest]) < 0.005
        assert np.allclose(f.cam_to_world[:3, :3] @ f.cam_to_world[:3, :3].T, np.eye(3), atol=1e-9)


def test_rgb_and_depth_lists_are_associated(tmp_path):
    """rgb.txt and depth.txt (comments skipped) are associated in order; without a
    groundtruth.txt the frames have no pose."""
    (tmp_path / "rgb.txt").write_text("# colour\n1.000 rgb/a.png\n1.033 rgb/b.png\n")
    (tmp_path / "depth.txt").write_text("1.004 depth/a.png\n1.030 depth/b.png\n")
    for p in ("rgb/a.png", "rgb/b.png", "depth/a.png", "depth/b.png"):
        (tmp_path / p).parent.mkdir(exist_ok=True)
        (tmp_path / p).write_bytes(b"")
    frames = load_tum_sequence(str(tmp_path))
    assert [os.path.basename(f.depth_path) for f in frames] == ["a.png", "b.png"]
    assert frames[0].cam_to_world is None


def test_bad_inputs_name_file_and_line(tmp_path):
    """A short trajectory line is an error naming the file and its line; a pose asked for
    outside the trajectory's time span is refused."""
    (tmp_path / "groundtruth.txt").write_text("1.0 0 0 0 0 0 0 1\n1.1 0 0 0\n")
    with pytest.raises(mixray.InputError) as err:
        read_trajectory(str(tmp_path / "groundtruth.txt"))
    assert "groundtruth.txt" in str(err.value) and "line 2" in str(err.value)
    traj = read_trajectory(os.path.join(FR1, "groundtruth.txt"))
    with pytest.raises(mixray.InputError, match="outside the trajectory"):
        traj.pose(float(traj.times[-1]) + 10)


def _corners(gray, depth_m, count_percentile=97.0, spacing=15, margin=30):
    """Harris corners on smooth depth (no depth edge within 3 px), away from the border."""
    from scipy import ndimage

    gx, gy = ndimage.sobel(gray, 1), ndimage.sobel(gray, 0)
    sxx, syy, sxy = (ndimage.gaussian_filter(a, 2) for a in (gx * gx, gy * gy, gx * gy))
    response = sxx * syy - sxy**2 - 0.05 * (sxx + syy) ** 2
    smooth = (ndimage.minimum_filter(depth_m, 7) > 0) & (
        ndimage.maximum_filter(depth_m, 7) - ndimage.minimum_filter(depth_m, 7) < 0.02
    )
    peaks = (response == ndimage.maximum_filter(response, spacing)) & (
        response > np.percentile(response, count_percentile)
    )
    rc = np.argwhere(peaks & smooth)
    h, w = gray.shape
    return rc[(rc[:, 0] > margin) & (rc[:, 0] < h - margin) & (rc[:, 1] > margin) & (rc[:, 1] < w - margin)]


def _reprojection_errors(gray, depth, poses, intr, a, b, patch=7, search=5):
    """Pixel distance between where frame a's corners project into frame b (depth + poses)
    and where their 15 x 15 patch matches best (NCC > 0.9, sub-pixel parabola fit)."""
    from numpy.lib.stride_tricks import sliding_window_view

    to_b = np.linalg.inv(poses[b]) @ poses[a]
    errors = []
    for v, u in _corners(gray[a], depth[a]):
        z = depth[a][v, u]
        q = to_b @ np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z, 1.0])
        up, vp = intr.fx * q[0] / q[2] + intr.cx, intr.fy * q[1] / q[2] + intr.cy
        ui, vi = int(round(up)), int(round(vp))
        r = patch + search
        if not (r <= ui < gray[b].shape[1] - r and r <= vi < gray[b].shape[0] - r):
            continue
        tpl = gray[a][v - patch : v + patch + 1, u - patch : u + patch + 1]
        win = sliding_window_view(gray[b][vi - r : vi + r + 1, ui - r : ui + r + 1], tpl.shape)
        t0 = tpl - tpl.mean()
        w0 = win - win.mean(axis=(2, 3), keepdims=True)
        ncc = (w0 * t0).sum(axis=(2, 3)) / np.sqrt((w0**2).sum(axis=(2, 3)) * (t0**2).sum() + 1e-9)
        iy, ix = np.unravel_index(np.argmax(ncc), ncc.shape)
        if ncc[iy, ix] < 0.9 or iy in (0, 2 * search) or ix in (0, 2 * search):
            continue
        sub = lambda m, c, p: 0.5 * (m - p) / (m - 2 * c + p)  # noqa: E731
        du = ix - search + sub(ncc[iy, ix - 1], ncc[iy, ix], ncc[iy, ix + 1])
        dv = iy - search + sub(ncc[iy - 1, ix], ncc[iy, ix], ncc[iy + 1, ix])
        errors.append(np.hypot(ui + du - up, vi + dv - vp))
    return np.array(errors)


def test_static_points_reproject_across_frames_within_a_pixel():
    """Pose convention (camera-to-world, TUM quaternion order, interpolation to the colour
    timestamps): a corner of frame k, back-projected with its depth and moved by the ground
    truth poses into frame k + 1, lands where its image patch is found there. Pooled over the
    four pairs the median error is under 1 px (measured 0.94; per pair 0.96, 0.61, 0.69, 2.28 px:
    the last pair is the most motion-blurred). Inverted poses (world-to-camera) find almost
    no match."""
    import imageio.v3 as iio

    frames = load_tum_sequence(FR1)
    gray = [iio.imread(f.color_path).astype(np.float32).mean(-1) for f in frames]
    depth = [iio.imread(f.depth_path) / 5000.0 for f in frames]
    poses = [f.cam_to_world for f in frames]
    intr = TUM_INTRINSICS["freiburg1"]
    pairs = [_reprojection_errors(gray, depth, poses, intr, k, k + 1) for k in range(4)]
    assert all(len(e) >= 30 for e in pairs), [len(e) for e in pairs]
    assert np.median(np.concatenate(pairs)) < 1.0, [float(np.median(e)) for e in pairs]
    inverted = [np.linalg.inv(p) for p in poses]
    assert len(_reprojection_errors(gray, depth, inverted, intr, 0, 1)) < 0.2 * len(pairs[0])
