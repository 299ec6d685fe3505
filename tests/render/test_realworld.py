"""The real-world map (render.realworld): the surface of a synthetic plane, and the
screen-space march against it, checked against the analytic plane."""

from __future__ import annotations

import numpy as np
import pytest

from mixray.eval.synthetic import plane_capture
from mixray.render.camera import Intrinsics, backproject
from mixray.render.realworld import RealWorldMap, normals_from_points, single_frame_surface

from ..helpers import FLOOR_Y, pitched_pose

W, H = 48, 36
INTR = Intrinsics(40.0, 40.0, 23.5, 17.5)


def tilted_normal(about_x_deg: float, about_y_deg: float) -> np.ndarray:
    """A unit plane normal facing the camera (-z), tilted about x and then y."""
    a, b = np.radians(about_x_deg), np.radians(about_y_deg)
    return np.array([np.sin(b) * np.cos(a), np.sin(a), -np.cos(b) * np.cos(a)])


def angle_deg(n, m):
    return np.degrees(np.arccos(np.clip(np.sum(n * m, axis=-1), -1.0, 1.0)))


def march(realmap, origins, directions):
    """realmap.march on NumPy rays (camera = world frame here): hit, t (m), hit pixel."""
    import mitsuba as mi

    hit, t, pixel = realmap.march(
        mi.Point3f(origins.T.astype(np.float32)), mi.Vector3f(directions.T.astype(np.float32)), mi.Bool(True)
    )
    return np.array(hit), np.array(t), np.array(pixel)


def schedule(settings) -> np.ndarray:
    """The march's step distances t_k = t_start growth^k (m), in fp32 as the march has them."""
    t = [np.float32(settings.t_start_m)]
    for _ in range(settings.steps - 1):
        t.append(t[-1] * np.float32(settings.growth))
    return np.array(t, np.float64)


def predicted_crossing(realmap, origins, directions):
    """Per ray, from the march's own surface model (z_far: the filled depth plus the pixel's
    slack, at each step's nearest pixel): the first step behind the surface, k* (steps if
    none), and whether every step up to k* lies inside the image and beyond the near plane,
    i.e. whether a march that catches every crossing step reports a hit."""
    s, intr, h, w = realmap.settings, realmap.intr, realmap.height, realmap.width
    z_far = np.array(realmap.z_far).reshape(h, w)
    p = origins[:, None, :] + schedule(s)[None, :, None] * directions[:, None, :]
    u, v = intr.project(p[..., 0], p[..., 1], p[..., 2])
    col, row = np.round(u).astype(int), np.round(v).astype(int)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h) & (p[..., 2] > s.near_m)
    dz = p[..., 2] - z_far[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
    behind = inside & (dz > 0)
    k_star = np.where(behind.any(axis=1), behind.argmax(axis=1), s.steps)
    steps = np.arange(s.steps)[None, :]
    reaches = np.all(inside | (steps > k_star[:, None]), axis=1) & (k_star < s.steps)
    return k_star, reaches


def test_normals_of_exact_plane_depth_are_the_planes_normal():
    """Normals from the back-projected points of a plane's exact depth: central (or, at the
    border, one-sided) differences of points on a plane lie in it, so every pixel's normal is
    the plane's, facing the camera, to fp32 rounding (0.05 degrees)."""
    for tilt in ((0, 0), (35, 20), (60, 0), (-20, 45)):
        n = tilted_normal(*tilt)
        capture = plane_capture([0, 0, 2.0], n, INTR, W, H)
        got = normals_from_points(backproject(capture.depth_m, INTR))
        assert angle_deg(got, n).max() < 0.05, tilt


def test_single_frame_map_of_a_plane_keeps_its_normal_and_depth():
    """The single-frame map (hole filling, bilateral smoothing, normals) of a synthetic
    plane, away from the border (the 3-pixel bilateral window plus the 10-pixel normal
    baseline, 13 px): the normal is the plane's within 0.5 degrees (measured up to 0.2: the
    bilateral mean of a plane's depth is not quite planar, as 1/z, not z, is affine in the
    pixel coordinates; far below the filter's 40-degree normal test and a Kinect map's
    few-degree steps), the depth within 0.1 %; and the map's world normals are the camera
    normals turned by the capture's pose."""
    inner = (slice(13, -13), slice(13, -13))
    for tilt in ((0, 0), (35, 20), (60, 0), (-20, 45)):
        n = tilted_normal(*tilt)
        capture = plane_capture([0, 0, 2.0], n, INTR, W, H)
        surface = single_frame_surface(capture.depth_m, INTR)
        assert angle_deg(surface.normal_cam, n)[inner].max() < 0.5, tilt
        assert np.abs(surface.depth_m / capture.depth_m - 1)[inner].max() < 1e-3, tilt
    pose = pitched_pose(50)
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], INTR, W, H, cam_to_world=pose)
    world = np.array(RealWorldMap(capture).normal_world).T.reshape(H, W, 3)
    assert angle_deg(world, np.array([0.0, -1.0, 0.0]))[inner].max() < 0.5


def test_single_frame_normals_of_a_plane_hold_up_to_the_border():
    """The same as above on every pixel, the border included: 0.5 degrees."""
    n = tilted_normal(35, 20)
    surface = single_frame_surface(plane_capture([0, 0, 2.0], n, INTR, W, H).depth_m, INTR)
    assert angle_deg(surface.normal_cam, n).max() < 0.5


def test_march_against_a_fronto_parallel_plane_is_exact():
    """A plane z = D facing the camera: its z_far is D (1 + 1e-3) everywhere (no depth change
    between pixels, so the slack is its 0.1 % floor), so a ray's depth difference to it is
    linear in t and the linear refinement between the last step in front and the first
    behind is exact: t = (z_far - o_z) / d_z, the analytic distance plus the slack's
    1e-3 D / d_z, to fp32 rounding (1e-5 m). Rays aimed at points of the plane in and well
    outside the image: a ray is a hit exactly when its steps reach the plane inside the
    image (left the image first: a miss), at the pixel the analytic point projects to."""
    depth = 2.0
    realmap = RealWorldMap(plane_capture([0, 0, depth], [0, 0, -1], INTR, W, H))
    z_far = np.float32(depth * (1 + 1e-3))
    assert np.allclose(np.array(realmap.z_far), z_far, rtol=1e-6)
    rng = np.random.default_rng(1)
    n = 4000
    oz = rng.uniform(0.3, 1.6, n)
    origins = np.stack(
        [(rng.uniform(4, W - 5, n) - INTR.cx) / INTR.fx * oz, (rng.uniform(4, H - 5, n) - INTR.cy) / INTR.fy * oz, oz],
        1,
    )
    tu, tv = rng.uniform(-0.3 * W, 1.3 * W, n), rng.uniform(-0.3 * H, 1.3 * H, n)
    targets = np.stack([(tu - INTR.cx) / INTR.fx * depth, (tv - INTR.cy) / INTR.fy * depth, np.full(n, depth)], 1)
    d = targets - origins
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit, t, pixel = march(realmap, origins, d)
    k_star, reaches = predicted_crossing(realmap, origins, d)
    assert 0.2 < reaches.mean() < 0.8  # both outcomes are well represented
    assert np.array_equal(hit, reaches)
    assert np.all(k_star[hit] >= 1)  # every hit is refined (its first step is in front)
    t_expected = (float(z_far) - origins[:, 2]) / d[:, 2]
    assert np.max(np.abs(t[hit] - t_expected[hit])) < 1e-5
    assert np.all(np.isinf(t[~hit]))
    p = origins + t_expected[:, None] * d
    u, v = INTR.project(p[:, 0], p[:, 1], p[:, 2])
    assert np.array_equal(pixel[hit], (np.round(v) * W + np.round(u)).astype(int)[hit])


def test_rays_that_leave_the_image_or_turn_back_miss():
    """From a point in front of the plane: a ray parallel to it (it leaves the image), one
    aimed at a point of the plane outside the image, and one towards the camera (it passes
    the near plane) all miss, with t = inf."""
    realmap = RealWorldMap(plane_capture([0, 0, 2.0], [0, 0, -1], INTR, W, H))
    origin = np.array([0.05, -0.02, 1.0])
    outside = np.array([(W + 20 - INTR.cx) / INTR.fx * 2.0, 0.0, 2.0])  # 20 px right of the image
    directions = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], outside - origin, [-0.05, 0.02, -1.0]])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    hit, t, _ = march(realmap, np.repeat(origin[None], 4, 0), directions)
    assert not hit.any() and np.all(np.isinf(t))
    # The control: straight at the plane, a hit at the analytic distance (+ the slack).
    hit, t, _ = march(realmap, origin[None], np.array([[0.0, 0.0, 1.0]]))
    assert hit[0] and t[0] == pytest.approx(1.0 + 2e-3, abs=1e-5)


def test_march_against_a_slanted_plane_hits_behind_it_within_the_refinement_error():
    """A plane tilted 35 and 20 degrees, rays from near the camera to points of it inside the
    image. Where the march hits, the hit lies behind the analytic intersection t* (the march
    meets z_far, the surface pushed back by the pixel's slack) by no more than the
    refinement's error: that of the linear refinement itself between the bracketing steps
    t_a < t* < t_b on the exact plane, |t_lin - t*|, plus the depth offset of the march's
    surface model (the nearest pixel's depth, up to half a pixel's depth change per axis
    from the point's, plus the slack, their sum below gx + gy + 1e-3 z at the hit pixel)
    over the depth difference's slope along the ray. The bracket is ~30 % of t; the error
    must stay within this bound, not within the bracket's width."""
    n = tilted_normal(35, 20)
    c = n @ np.array([0, 0, 2.0])
    capture = plane_capture([0, 0, 2.0], n, INTR, W, H)
    realmap = RealWorldMap(capture)
    rng = np.random.default_rng(2)
    count = 3000
    oz = rng.uniform(0.1, 0.5, count)
    origins = np.stack(
        [
            (rng.uniform(10, W - 11, count) - INTR.cx) / INTR.fx * oz,
            (rng.uniform(8, H - 9, count) - INTR.cy) / INTR.fy * oz,
            oz,
        ],
        1,
    )
    r = np.stack(
        [
            (rng.uniform(8, W - 9, count) - INTR.cx) / INTR.fx,
            (rng.uniform(6, H - 7, count) - INTR.cy) / INTR.fy,
            np.ones(count),
        ],
        1,
    )
    d = r * (c / (r @ n))[:, None] - origins
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit, t, _ = march(realmap, origins, d)
    assert hit.mean() > 0.99
    t_star = (c - origins @ n) / (d @ n)

    def plane_depth(p):  # the plane's depth through p's projection
        return c * p[..., 2] / (p @ n)

    ts = schedule(realmap.settings)
    k = np.searchsorted(ts, t_star)
    t_a, t_b = ts[k - 1], ts[k]
    p_a, p_b = origins + t_a[:, None] * d, origins + t_b[:, None] * d
    dz_a, dz_b = p_a[:, 2] - plane_depth(p_a), p_b[:, 2] - plane_depth(p_b)
    t_lin = t_a + (t_b - t_a) * (-dz_a) / (dz_b - dz_a)
    slope = (dz_b - dz_a) / (t_b - t_a)
    depth = capture.depth_m.astype(np.float64)
    p = origins + t_star[:, None] * d
    u, v = INTR.project(p[:, 0], p[:, 1], p[:, 2])
    col, row = np.clip(np.round(u).astype(int), 1, W - 2), np.clip(np.round(v).astype(int), 1, H - 2)
    gx = np.maximum(np.abs(depth[row, col + 1] - depth[row, col]), np.abs(depth[row, col] - depth[row, col - 1]))
    gy = np.maximum(np.abs(depth[row + 1, col] - depth[row, col]), np.abs(depth[row, col] - depth[row - 1, col]))
    bound = np.abs(t_lin - t_star) + (gx + gy + 1e-3 * depth[row, col]) / slope + 1e-5
    late = (t - t_star)[hit]
    assert np.all(late >= -np.abs(t_lin - t_star)[hit] - 1e-5)
    assert np.all(late <= bound[hit])
    assert np.median(late / (t_b - t_a)[hit]) < 0.25  # the refinement does better than the bracket


def test_march_catches_every_step_that_crosses_a_slanted_floor():
    """Rays from 0.2 m above a real floor seen 50 degrees down, cosine-distributed over the
    downward half: every ray whose steps reach the floor (by the march's own surface model,
    z_far at each step's nearest pixel) inside the image is a hit, as the march promises
    ('a step crossing the surface is caught whatever its length'), up to 0.1 % for fp32
    rounding at a step's edge (a window that adds the surface's own depth change along the
    step, |du| g_u + |dv| g_v from the smaller one-sided gradients, misses 1 in 7571)."""
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], INTR, W, H, cam_to_world=pitched_pose(50))
    realmap = RealWorldMap(capture)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 1] > 0.05]  # downwards (world y points down)
    origin_world = np.array([0.0, FLOOR_Y - 0.2, 1.0])
    to_cam = capture.cam_to_world[:3, :3].T  # the pose is a rotation about the camera centre
    origins, d_cam = np.repeat((to_cam @ origin_world)[None], len(d), 0), d @ to_cam.T
    hit, _, _ = march(realmap, np.repeat(origin_world[None], len(d), 0), d)
    _, reaches = predicted_crossing(realmap, origins, d_cam)  # the prediction works in the camera frame
    assert reaches.mean() > 0.5
    missed = (~hit[reaches]).mean()
    assert missed < 1e-3, f"{missed:.1%} of the crossings missed"


def test_holes_take_the_depth_of_the_nearest_measured_pixel():
    """Zero depth takes the nearest measured pixel's depth: a hole across the edge of a 1 m
    and a 3 m region takes 1 m in its columns nearer the 1 m pixels, 3 m in those nearer the
    3 m ones (the columns next to the edge, where the two distances are within the 5 x 5
    chamfer estimate's error, are not checked); a measured pixel keeps its depth."""
    from mixray.render.realworld import fill_holes

    depth = np.full((20, 30), 1.0, np.float32)
    depth[:, 15:] = 3.0
    depth[5:15, 5:25] = 0.0  # a hole across the edge at column 15
    filled = fill_holes(depth)
    assert np.all(filled > 0)
    np.testing.assert_array_equal(filled[depth > 0], depth[depth > 0])
    rows = slice(5, 15)
    # Columns 5-12 are nearer the 1 m pixels (left, above, below), 17-24 nearer the 3 m ones.
    assert np.all(filled[rows, 5:13] == 1.0) and np.all(filled[rows, 17:25] == 3.0)


def test_rays_marched_together_answer_as_each_alone():
    """``march_rays`` steps several rays of one origin in one loop, each frozen once it has
    hit, left the image or taken its steps: every ray's (hit, t, pixel) is bit for bit its
    answer marched alone, whichever of a pair stops first (rays at the plane in and outside
    the image, and away from it, so that pairs stop at very different steps)."""
    import mitsuba as mi

    depth = 2.0
    realmap = RealWorldMap(plane_capture([0, 0, depth], tilted_normal(25, -15), INTR, W, H))
    rng = np.random.default_rng(7)
    n = 3000
    oz = rng.uniform(0.3, 1.6, n)
    origins = np.stack(
        [(rng.uniform(4, W - 5, n) - INTR.cx) / INTR.fx * oz, (rng.uniform(4, H - 5, n) - INTR.cy) / INTR.fy * oz, oz],
        1,
    )
    directions = rng.normal(size=(2, n, 3))
    directions[0, :, 2] = np.abs(directions[0, :, 2])  # towards the plane ...
    directions /= np.linalg.norm(directions, axis=2, keepdims=True)  # ... and anywhere
    active = [rng.uniform(size=n) < 0.9, np.ones(n, bool)]
    o = mi.Point3f(origins.T.astype(np.float32))
    rays = [(mi.Vector3f(d.T.astype(np.float32)), mi.Bool(a)) for d, a in zip(directions, active)]
    together = realmap.march_rays(o, rays)
    hits = [np.array(h) for h, _, _ in together]
    assert 0.2 < hits[0].mean() < 0.9 and hits[1].mean() < hits[0].mean()  # they stop apart
    for (d, a), answer in zip(rays, together):
        alone = realmap.march(o, d, a)
        for x, y in zip(answer, alone):
            assert np.array_equal(np.array(x), np.array(y))
