"""The pinhole camera model (render.camera): one model for projection, back-projection and
camera rays, NumPy and Dr.Jit alike."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mixray.render.camera import (
    Intrinsics,
    backproject,
    camera_rays,
    face_against,
    pixel_centre_rays,
    pixel_directions,
    pose_to_matrix,
)

INTR = Intrinsics(52.0, 48.0, 19.3, 14.6)
W, H = 40, 30


def test_project_inverts_backproject():
    """Every pixel's back-projected point (any depth) projects onto that pixel's centre,
    (u, v) = (column, row), to fp32 rounding (1e-4 px at these magnitudes)."""
    depth = np.random.default_rng(0).uniform(0.3, 7.0, (H, W)).astype(np.float32)
    p = backproject(depth, INTR)
    assert np.allclose(p[..., 2], depth)
    u, v = INTR.project(p[..., 0], p[..., 1], p[..., 2])
    rows, cols = np.mgrid[0:H, 0:W]
    assert np.max(np.abs(u - cols)) < 1e-4 and np.max(np.abs(v - rows)) < 1e-4


def test_pixel_directions_are_the_back_projected_rays():
    """pixel_directions are unit vectors along the back-projected points (the same rays)."""
    d = pixel_directions(INTR, W, H)
    p = backproject(np.ones((H, W), np.float32), INTR)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    assert np.allclose(d, p / np.linalg.norm(p, axis=-1, keepdims=True), atol=1e-6)


def test_pose_is_tum_camera_to_world():
    """A TUM pose ``tx ty tz qx qy qz qw`` is the rotation scipy reads from that quaternion
    (scalar last) and the translation; the quaternion's scale does not matter; a zero one is
    refused."""
    q = np.array([0.1, -0.4, 0.3, 0.8])
    m = pose_to_matrix([1.0, 2.0, 3.0, *(2.5 * q)])
    assert np.allclose(m[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
    assert np.allclose(m[:3, 3], [1, 2, 3]) and np.allclose(m[3], [0, 0, 0, 1])
    with pytest.raises(ValueError):
        pose_to_matrix([0, 0, 0, 0, 0, 0, 0])


def test_camera_rays_leave_the_camera_through_their_pixels():
    """pixel_centre_rays of a posed camera: from the camera's centre, unit length, and a point
    at any distance t along ray i lies at z-depth t dir_cam_z and projects back to pixel
    (i % W, i // W)."""
    pose = pose_to_matrix([0.3, -0.2, 1.1, 0.2, 0.1, -0.3, 0.9])
    o, d, dz = pixel_centre_rays(INTR, pose, W, H)
    o, d, dz = np.array(o).T, np.array(d).T, np.array(dz)
    assert np.allclose(o, pose[:3, 3], atol=1e-6)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    t = 2.7
    cam = (o + t * d - pose[:3, 3]) @ pose[:3, :3]  # world -> camera
    assert np.allclose(cam[:, 2], t * dz, rtol=1e-5)
    u, v = INTR.project(cam[:, 0], cam[:, 1], cam[:, 2])
    index = np.arange(W * H)
    assert np.max(np.abs(u - index % W)) < 1e-3 and np.max(np.abs(v - index // W)) < 1e-3


def test_camera_rays_at_sub_pixel_positions():
    """camera_rays through continuous image positions project back to those positions."""
    import mitsuba as mi

    px, py = np.array([0.25, 13.6, 38.9]), np.array([-0.4, 7.5, 29.3])
    _, d, dz = camera_rays(INTR, np.eye(4), mi.Float(px), mi.Float(py))
    d = np.array(d).T
    u, v = INTR.project(d[:, 0], d[:, 1], d[:, 2])
    assert np.allclose(u, px, atol=1e-4) and np.allclose(v, py, atol=1e-4)
    assert np.allclose(np.array(dz), d[:, 2])


def test_face_against_turns_normals_towards_the_viewer_in_numpy_and_drjit():
    """face_against flips exactly the normals that point along the view direction, the same
    in NumPy and Dr.Jit."""
    import mitsuba as mi

    rng = np.random.default_rng(2)
    n = rng.normal(size=(100, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = rng.normal(size=(100, 3))
    out = face_against(n, d)
    assert np.all(np.sum(out * d, axis=1) <= 0)
    assert np.allclose(np.abs(out), np.abs(n))
    out_dr = face_against(mi.Vector3f(n.T.astype(np.float32)), mi.Vector3f(d.T.astype(np.float32)))
    assert np.allclose(np.array(out_dr).T, out, atol=1e-6)
