"""Real geometry beyond the screen (render/realgeometry.py): the depth mesh, the extended
planes and the modes that trace them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.environment import constant_environment
from mixray.render.realgeometry import GeometrySettings, depth_mesh_arrays, ransac_plane
from mixray.render.tracer import TraceSettings

from ..helpers import FLOOR_Y, pitched_pose, sphere

INTR = Intrinsics(60.0, 60.0, 39.5, 29.5)
W, H = 80, 60


def test_depth_mesh_is_cut_at_a_depth_step():
    """Two fronto-parallel planes at 1 m and 2 m side by side: no triangle joins them (no
    skin across the step), and every quad within one plane keeps both its triangles."""
    depth = np.where(np.arange(W)[None, :] < W // 2, 1.0, 2.0).astype(np.float32) * np.ones((H, 1), np.float32)
    vertices, faces = depth_mesh_arrays(depth, INTR, np.eye(4), max_edge_ratio=0.05)
    z = vertices[:, 2][faces]
    assert np.all(z.max(axis=1) - z.min(axis=1) < 1e-6)  # each triangle on one plane
    assert len(faces) == 2 * (H - 1) * (W - 2)  # all quads but the column of quads across the step


def test_a_coarser_depth_mesh_keeps_the_frame_and_the_cut():
    """Vertices every 2nd pixel (the renderer's default) on the same two planes: the mesh
    spans the whole frame (its last row and column are vertices, 1 px from the ones before:
    W and H are even), no triangle crosses the step, and every quad off it is kept; the
    cut rule is per pixel of spacing: a surface 2 % deeper per pixel, whose edges are mostly
    above 2.5 % of its depth per pixel (so its 2-pixel edges mostly above 5 %), keeps every
    quad at either spacing."""
    depth = np.where(np.arange(W)[None, :] < W // 2, 1.0, 2.0).astype(np.float32) * np.ones((H, 1), np.float32)
    vertices, faces = depth_mesh_arrays(depth, INTR, np.eye(4), max_edge_ratio=0.05, stride=2)
    rows, cols = H // 2 + 1, W // 2 + 1
    assert len(vertices) == rows * cols
    corners = vertices[[0, -1], :2] / vertices[[0, -1], 2:]  # the first and last pixel's rays
    np.testing.assert_allclose(corners, [[-39.5 / 60, -29.5 / 60], [39.5 / 60, 29.5 / 60]], atol=1e-6)
    z = vertices[:, 2][faces]
    assert np.all(z.max(axis=1) - z.min(axis=1) < 1e-6)
    assert len(faces) == 2 * (rows - 1) * (cols - 2)  # one column of quads spans the step
    steep = np.exp(0.02 * np.arange(W))[None, :].astype(np.float32) * np.ones((H, 1), np.float32)
    all_quads = 2 * (H - 1) * (W - 1)
    assert len(depth_mesh_arrays(steep, INTR, np.eye(4), max_edge_ratio=0.025)[1]) < 0.1 * all_quads
    for stride, (n_rows, n_cols) in ((1, (H, W)), (2, (rows, cols))):
        _, faces = depth_mesh_arrays(steep, INTR, np.eye(4), max_edge_ratio=0.05, stride=stride)
        assert len(faces) == 2 * (n_rows - 1) * (n_cols - 1), stride


def test_ransac_finds_a_noisy_plane_among_outliers():
    """2000 points on a tilted 1 m^2 plane with 3 mm of normal noise (5 sigma inside the 1.5 cm
    inlier distance: all of them are inliers but ~1e-3 by chance) among 1000 points uniform
    in a 1 m cube around it (the 3 cm band holds 3 % of them: 30, Poisson sd 5.5): the fit's
    normal within 0.5 degree (the refit's error is ~0.003 / sqrt(2000) rad), every plane point
    found, at most 60 of the others; the same seed gives the same plane."""
    rng = np.random.default_rng(7)
    true_n = np.array([0.3, -0.9, 0.2]) / np.linalg.norm([0.3, -0.9, 0.2])
    u = np.cross(true_n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(true_n, u)
    centre = np.array([0.1, 0.2, 1.5])
    st = rng.uniform(-0.5, 0.5, (2000, 2))
    on_plane = centre + st[:, :1] * u + st[:, 1:] * v + rng.normal(0, 0.003, (2000, 1)) * true_n
    others = centre + rng.uniform(-0.5, 0.5, (1000, 3))
    points = np.concatenate([on_plane, others])
    normal, offset, inliers = ransac_plane(points, 0.015, 500, np.random.default_rng(0))
    assert np.degrees(np.arccos(min(1.0, abs(normal @ true_n)))) < 0.5
    assert abs(abs(offset) - abs(true_n @ centre)) < 0.002
    assert np.isin(np.arange(2000), inliers).all()
    assert (inliers >= 2000).sum() <= 60
    again = ransac_plane(points, 0.015, 500, np.random.default_rng(0))
    assert np.array_equal(again[2], inliers) and np.array_equal(again[0], normal)


def test_no_plane_is_fitted_to_too_few_or_collinear_points():
    """No points, two points, and points on one line hold no plane: none is fitted."""
    from mixray.render.realgeometry import dominant_planes

    line = np.outer(np.linspace(0.0, 1.0, 50), [1.0, 2.0, 3.0])
    for points in (np.zeros((0, 3)), line[:2], line):
        assert dominant_planes(points, np.ones_like(points), np.zeros(3), GeometrySettings()) == []


def render_sphere_over_floor(mode: str, planes: bool, seeds=range(4)):
    """A grey virtual sphere floating above a real floor seen 50 degrees from above, under a
    constant white sky: (the renderer, mean E_dir_v over the frames, the last frame)."""
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], INTR, W, H, cam_to_world=pitched_pose(50))
    centre = capture.cam_to_world[:3, :3] @ np.array([0.0, 0.0, 1.2])
    centre[1] = FLOOR_Y - 0.35  # 35 cm above the floor
    ball = sphere(centre.tolist(), 0.12, albedo=(0.5, 0.5, 0.5))
    scene = Scene(
        capture,
        constant_environment(),
        [ball],
        TraceSettings(aa=4, secondary=4),
        geometry=GeometrySettings(mode=mode, extend_planes=planes),
    )
    renderer = Renderer(scene)
    frames = [renderer.render(seed=s, filtered=False) for s in seeds]
    return renderer, np.mean([f.buffers.E_dir_v[..., 1] for f in frames], axis=0), frames[-1]


def rectangle_blocked_fraction(points, normals, plane, n_dirs=4096, seed=0):
    """Per point, the cosine-weighted fraction of its hemisphere (about its normal) whose
    rays hit ``plane``'s rectangle: the exact geometry, by stratified quadrature."""
    rng = np.random.default_rng(seed)
    k = int(np.sqrt(n_dirs))
    u = (np.arange(k)[:, None] + rng.random((k, k))) / k
    v = (np.arange(k)[None, :] + rng.random((k, k))) / k
    r, phi = np.sqrt(u.ravel()), 2 * np.pi * v.ravel()
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1 - r * r, 0))], -1)
    out = []
    for p, n in zip(points, normals):
        a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        a /= np.linalg.norm(a)
        d = local @ np.stack([a, np.cross(n, a), n])
        denom = d @ plane.normal
        t = ((plane.centre - p) @ plane.normal) / np.where(np.abs(denom) > 1e-12, denom, np.nan)
        q = p + t[:, None] * d - plane.centre
        inside = (np.abs(q @ plane.axes[0]) <= plane.half_extent[0]) & (
            np.abs(q @ plane.axes[1]) <= plane.half_extent[1]
        )
        out.append(np.mean((t > 0) & inside))
    return np.array(out)


def test_extended_floor_occludes_a_sphere_as_its_rectangle_says():
    """With the floor continued beyond the frame (hybrid + planes), a sphere pixel's direct
    irradiance under a constant sky L is pi L (1 - b), b the cosine-weighted share of its
    hemisphere that meets the found plane's rectangle (quadrature of the exact geometry).
    Tolerance: the estimator is pi L V per sample (V in {0, 1}); the mean over the sphere's
    pixels' samples has relative standard error sqrt(b / ((1 - b) N)); 4 of them plus 1 %
    for the quadrature and the pixels' mean positions. The screen-only mode, which misses
    the floor outside the image, must come out brighter by more than that."""
    renderer, e_dir_v, frame = render_sphere_over_floor("hybrid", True)
    (plane,) = renderer.real_geometry.planes  # the floor, and nothing else
    assert abs(plane.normal @ np.array([0.0, -1.0, 0.0])) > 0.999
    b = frame.buffers
    mask = b.M < 1e-6
    blocked = rectangle_blocked_fraction(b.position_v[mask], b.normal_v[mask], plane)
    expected = np.pi * (1 - blocked)
    n_samples = 4 * 16 * mask.sum()
    tolerance = 4 * np.sqrt(blocked.mean() / ((1 - blocked.mean()) * n_samples)) + 0.01
    assert e_dir_v[mask].mean() / expected.mean() == pytest.approx(1.0, abs=tolerance)
    assert blocked.mean() > 0.15  # the floor hides a real share of the visible sphere's sky
    _, screen_e, _ = render_sphere_over_floor("screen", False)
    assert screen_e[mask].mean() / expected.mean() > 1 + 2 * tolerance


def test_default_mode_is_hybrid_with_planes(floor_scene_parts):
    """The default ("hybrid" with planes) builds the depth mesh and the floor's plane;
    "screen" traces the march alone and builds no real shapes. With no virtual object in
    their way, a real pixel's rays keep the march's answer in hybrid: the real buffers of
    the two modes are the same, seed for seed."""
    capture, _ = floor_scene_parts
    renderer = Renderer(Scene(capture, constant_environment(), [], TraceSettings()))
    assert renderer.real_world.mode == "hybrid"
    assert renderer.real_geometry.mesh_scene is not None and len(renderer.real_geometry.planes) == 1
    screen = Scene(
        capture, constant_environment(), [], TraceSettings(), geometry=GeometrySettings("screen", extend_planes=False)
    )
    march = Renderer(screen)
    assert march.real_geometry is None and march.real_world.mode == "screen"
    hybrid_buffers, screen_buffers = (r.render(seed=2, filtered=False).buffers for r in (renderer, march))
    for name in ("E_dir_r", "E_ind_r", "dist_dir_r_min", "dist_ind_r_min"):
        assert np.array_equal(getattr(hybrid_buffers, name), getattr(screen_buffers, name)), name


def test_planes_stand_only_for_unseen_geometry(floor_scene_parts):
    """Rays that leave the visible floor never meet its own plane (origins within twice the
    RANSAC distance of a plane are its own points): 20 000 rays from the floor's pixels,
    5 mm under the fitted plane as depth noise puts them, into grazing directions (1-10
    degrees up, crossing the plane 3-30 cm away, some of them outside the image), traced
    against the planes, hit nothing; without the own-plane rule many do. The bare floor's E_dir_r under a constant sky L stays pi L with planes on
    (the mean over pixels within 4 standard errors of the table estimate)."""
    import mitsuba as mi

    capture, _ = floor_scene_parts
    scene = Scene(capture, constant_environment(), [], TraceSettings(), geometry=GeometrySettings("screen", True))
    renderer = Renderer(scene)
    assert len(renderer.real_geometry.planes) == 1
    rng = np.random.default_rng(3)
    n_rays = 20_000
    pixels = rng.integers(0, capture.shape[0] * capture.shape[1], n_rays)
    position = np.stack([np.asarray(c)[pixels] for c in renderer.realmap.position_world], -1)
    elevation = np.radians(rng.uniform(1.0, 10.0, n_rays))
    azimuth = rng.uniform(0, 2 * np.pi, n_rays)
    # World y points down: up is -y; the floor spans x and z.
    d = np.stack([np.cos(elevation) * np.cos(azimuth), -np.sin(elevation), np.cos(elevation) * np.sin(azimuth)], -1)
    origin = mi.Point3f((position + [0.0, 0.005, 0.0]).T.astype(np.float32))
    direction = mi.Vector3f(d.T.astype(np.float32))

    def hits():  # the planes alone (this mode has no depth mesh), as they answer the march's misses
        return int(np.asarray(renderer.real_geometry.trace(origin, direction, mi.Bool(True))[0]).sum())

    assert hits() == 0
    renderer.real_geometry.settings = replace(renderer.real_geometry.settings, plane_distance_m=1e-4)
    assert hits() > 1000  # the rule is what keeps them off
    renderer.real_geometry.settings = scene.geometry
    e = np.mean([renderer.render(seed=s, filtered=False).buffers.E_dir_r[..., 1] for s in range(2)], axis=0)
    assert e.mean() == pytest.approx(np.pi, rel=0.01)


def test_a_depth_map_too_coarse_for_any_triangle_leaves_hybrid_to_the_march(tmp_path):
    """write_scene's 16 x 12 plate 1 m away has 5 cm pixels, the edge rule's limit: every
    edge is cut, there is no mesh to meet, and hybrid renders what screen renders (both
    with the plate's plane extended)."""
    import mixray

    from ..helpers import write_scene

    screen_path = write_scene(tmp_path, render={"real_geometry": '"screen"', "extend_planes": "true"})
    screen = mixray.Renderer(mixray.load_scene(screen_path)).render(seed=0)
    hybrid_path = write_scene(tmp_path, render={"real_geometry": '"hybrid"', "extend_planes": "true"})
    renderer = mixray.Renderer(mixray.load_scene(hybrid_path))
    assert renderer.real_geometry.mesh_scene is None
    hybrid = renderer.render(seed=0)
    assert np.all(np.isfinite(hybrid.composite))
    assert np.abs(hybrid.composite - screen.composite).max() <= 1e-5 * screen.composite.max()


def test_a_real_pixel_in_an_unseen_walls_shadow_is_not_darkened_by_a_ball_in_it():
    """A real floor and a real wall 2 m ahead, seen 40 degrees from above, the wall rising
    out of the top of the image; a sun ahead at 45 degrees elevation; a ball in the sun's
    way of floor points whose sun rays meet the wall above the image. The march cannot see
    that part of the wall (its steps leave the image), so it lets those rays through, and
    nor does the depth mesh reach there: without planes the ball darkens those pixels'
    sun (E_sun_rv < E_sun_r). But the ball takes nothing from a sun the wall already hides,
    and hybrid + planes traces a real pixel's rays that a virtual surface blocks against
    the wall's extended plane too: on every floor pixel whose four sun-texel corner rays
    meet the ball and the wall above the image, E_sun_rv = E_sun_r, exactly."""
    from mixray.render.camera import pixel_directions
    from mixray.render.capture import Capture
    from mixray.render.environment import latlong_to_direction

    from .test_grazing import INTR as SUN_INTR
    from .test_grazing import MAP_H, MAP_W, low_sun
    from .test_grazing import H as SUN_H
    from .test_grazing import W as SUN_W

    z_wall = 2.0
    pose = pitched_pose(40)
    d_cam = pixel_directions(SUN_INTR, SUN_W, SUN_H)
    d = d_cam @ pose[:3, :3].T
    t = np.minimum(np.where(d[..., 1] > 0, FLOOR_Y / d[..., 1], np.inf), z_wall / d[..., 2])
    depth = (t * d_cam[..., 2]).astype(np.float32)
    color = np.full((SUN_H, SUN_W, 3), 0.4, np.float32)
    capture = Capture(color=color, depth_m=depth, intrinsics=SUN_INTR, cam_to_world=pose, exposure=1.0)
    env, _, (row, col), _ = low_sun(45.0, 0.0)
    centre, radius = np.array([0.0, FLOOR_Y - 0.177, 1.577]), 0.06  # 25 cm along the sun ray from z = 1.4
    ball = sphere(centre, radius, albedo=(0.5, 0.5, 0.5))

    def frame(planes: bool):
        geometry = GeometrySettings(mode="hybrid", extend_planes=planes)
        renderer = Renderer(Scene(capture, env, [ball], TraceSettings(aa=4, secondary=4), geometry=geometry))
        return renderer, renderer.render(seed=0, filtered=False).buffers

    renderer, b = frame(planes=True)
    walls = [p for p in renderer.real_geometry.planes if abs(p.normal[2]) > 0.99]
    assert len(walls) == 1

    points = t[..., None] * d  # the real surface at each pixel (camera at the origin)
    floor = (b.M == 1) & (np.abs(points[..., 1] - FLOOR_Y) < 1e-4)
    corners = [
        np.array(latlong_to_direction(np.array((col + du) / MAP_W), np.array((row + dv) / MAP_H)), float)
        for dv in (0, 1)
        for du in (0, 1)
    ]
    through_ball, above_image = [], []
    for corner in corners:
        oc = points - centre
        b_ = oc @ corner
        disc = b_ * b_ - (np.sum(oc * oc, axis=-1) - radius**2)
        through_ball.append((disc >= 0) & (-b_ + np.sqrt(np.maximum(disc, 0)) > 0))
        wall_hit = points + ((z_wall - points[..., 2]) / corner[2])[..., None] * corner
        wall_cam = wall_hit @ pose[:3, :3]  # world to camera (a rotation: camera at the origin)
        _, v = SUN_INTR.project(wall_cam[..., 0], wall_cam[..., 1], wall_cam[..., 2])
        above_image.append(v < -0.5)
    shaded = np.logical_and.reduce(through_ball) & np.logical_and.reduce(above_image) & floor
    assert shaded.sum() >= 10
    _, unseen = frame(planes=False)
    assert unseen.E_sun_rv[shaded].sum() < 0.5 * unseen.E_sun_r[shaded].sum()
    np.testing.assert_array_equal(b.E_sun_rv[shaded], b.E_sun_r[shaded])


def test_a_plane_mesh_leaves_out_what_the_frame_sees(floor_scene_parts):
    """The floor's plane as the same-input peer gets it (``plane_meshes``): the squares whose
    centre projects into the image onto the visible floor are left out (the tracer ignores
    the plane there, and a peer's camera would see it), every other square is kept; so the
    kept share is the share of the rectangle outside the image, computed here by projecting
    the squares' centres with the camera model, to one square's share."""
    capture, _ = floor_scene_parts
    scene = Scene(capture, constant_environment(), [], TraceSettings(), geometry=GeometrySettings("hybrid", True))
    geometry = Renderer(scene).real_geometry
    (plane,) = geometry.planes
    cells = 40
    ((vertices, faces),) = geometry.plane_meshes(cells)
    assert vertices.shape == ((cells + 1) ** 2, 3) and faces.shape[1] == 3 and len(faces) % 2 == 0
    assert np.abs((vertices - plane.centre) @ plane.normal).max() < 1e-5  # on the plane
    first = faces[: len(faces) // 2]  # each kept square's first triangle: corners 0, 1, 2
    centres = (vertices[first[:, 0]] + vertices[first[:, 2]]) / 2  # the square's centre
    cam = (centres - capture.cam_to_world[:3, 3]) @ capture.cam_to_world[:3, :3]
    u, v = capture.intrinsics.project(cam[:, 0], cam[:, 1], cam[:, 2])
    h, w = capture.shape
    in_image = (cam[:, 2] > 0.05) & (u > 0) & (u < w - 1) & (v > 0) & (v < h - 1)
    assert not in_image.any()  # no kept square lies on the visible floor
    grid = (np.arange(cells) + 0.5) / cells * 2 - 1
    gu, gv = np.meshgrid(grid, grid)
    all_centres = (
        plane.centre
        + (gu.ravel()[:, None] * plane.axes[0] * plane.half_extent[0])
        + (gv.ravel()[:, None] * plane.axes[1] * plane.half_extent[1])
    )
    cam_all = (all_centres - capture.cam_to_world[:3, 3]) @ capture.cam_to_world[:3, :3]
    ua, va = capture.intrinsics.project(cam_all[:, 0], cam_all[:, 1], cam_all[:, 2])
    seen = (cam_all[:, 2] > 0.05) & (ua > -0.5) & (ua < w - 0.5) & (va > -0.5) & (va < h - 0.5)
    assert 0.05 < seen.mean() < 0.5  # the rectangle reaches well beyond the image
    assert len(faces) / 2 / cells**2 == pytest.approx(1 - seen.mean(), abs=2 / cells**2 + 0.01)
