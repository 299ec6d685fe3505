"""Analytic checks of the two-mode tracer (Algorithm 1, render.tracer).

Every Monte Carlo comparison is split in two, each with its own error:
* the render against the exact expectation *given the 4096-sample table* (the tolerance is
  4 standard errors of the per-pixel estimates, measured from the independent pixels or
  derived from the per-sample variance);
* the table's expectation against the analytic value (4 standard errors of an i.i.d.
  4096-sample estimate; the stratified table is usually much closer).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.environment import LUMINANCE, constant_environment, make_environment
from mixray.render.materials import Material
from mixray.render.realgeometry import GeometrySettings
from mixray.render.tracer import FOOTPRINT_SAMPLES, TraceSettings
from mixray.render.virtual import VirtualObject

from ..helpers import (
    FLOOR_Y,
    P_SUN,
    SUN_MAP_SHAPE,
    SUN_RADIANCE,
    SUN_SKY,
    SUN_TEXEL,
    camera_point,
    clip_polygon,
    image_footprint,
    mean_and_tolerance,
    offset_origin,
    pitched_pose,
    polygon_form_factor,
    rectangle,
    sphere,
    table_cosine_terms,
    texel_solid_angle,
)


def table_bound(x) -> float:
    """4 standard errors of an i.i.d. estimate of x's mean from its x.size samples."""
    return 4 * float(np.std(x)) / np.sqrt(x.size)


def test_furnace_unoccluded_plane_gives_pi_L():
    """A real plane alone under a constant environment of radiance L: no virtual object and
    a plane that cannot shadow or light itself, so E_dir_rv = E_dir_r exactly, no indirect
    light, M = 1; E_dir_r is unbiased for the table's expectation, and that is pi L within
    the table's i.i.d. bound (in fact within 1 %: the table is stratified)."""
    radiance = 1.7
    intr = Intrinsics(30.0, 30.0, 16.0, 12.0)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 32, 24)
    r = Renderer(Scene(capture, constant_environment((radiance,) * 3), [], TraceSettings(aa=4, secondary=16)))
    b = r.render(seed=3, filtered=False).buffers
    assert np.array_equal(b.E_dir_r, b.E_dir_rv)
    assert np.all(b.E_ind_r == 0) and np.all(b.E_ind_rv == 0)
    assert np.all(b.M == 1)
    _, x = table_cosine_terms(r.table, [0, 0, -1])
    mean, tol = mean_and_tolerance(b.E_dir_r[..., 1])
    assert abs(mean - x.mean()) < tol
    assert abs(x.mean() - np.pi * radiance) < table_bound(x)
    assert abs(x.mean() / (np.pi * radiance) - 1) < 0.01


def _ray_misses_sphere(origins, dirs, center, radius):
    """origins P x 3, dirs K x 3 -> P x K booleans (ray from origin misses the sphere)."""
    oc = center[None, :] - origins
    b = oc @ dirs.T
    c2 = np.sum(oc * oc, axis=1)[:, None] - b * b
    return ~((b > 0) & (c2 < radius * radius))


def test_sphere_shadow_on_plane_under_constant_environment():
    """A black sphere of radius r at height d over a real floor: per pixel, the share of the
    table's cosine-weighted samples the sphere blocks is what E_dir_rv / E_dir_r loses (4
    standard errors over the 49 pixels under it); at the foot point that share is the
    analytic (r / d)^2 of a cosine-weighted cone within the table's bound; the composite
    darkens the plate by the same ratio (differential rendering); and a black sphere sends
    no bounce light."""
    r_sphere, d_centre = 0.1, 0.2
    intr = Intrinsics(200.0, 200.0, 24.0, 18.0)  # ~7 mm per pixel at the foot
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50))
    foot = camera_point(capture, 24, 18)
    up = np.array([0.0, -1.0, 0.0])
    centre = foot + d_centre * up
    r = Renderer(Scene(capture, constant_environment(), [sphere(centre, r_sphere)], TraceSettings(aa=4, secondary=64)))
    frame = r.render(seed=11, filtered=False)
    b = frame.buffers
    patch = (slice(15, 22), slice(21, 28))  # 7 x 7 pixels around the foot, all real
    assert np.all(b.M[patch] == 1)
    assert np.all(b.E_ind_rv[patch] == 0)

    dirs, x = table_cosine_terms(r.table, up)
    pos = b.position[patch].reshape(-1, 3)
    origins = pos + up * (1e-3 + 1e-3 * np.linalg.norm(pos, axis=1))[:, None]
    unblocked = _ray_misses_sphere(origins, dirs, centre, r_sphere)
    expected_blocked = 1 - (unblocked * x).mean(axis=1) / x.mean()
    measured_blocked = 1 - (b.E_dir_rv[patch][..., 1] / b.E_dir_r[patch][..., 1]).ravel()
    mean_dev, tol = mean_and_tolerance(measured_blocked - expected_blocked)
    assert abs(mean_dev) < tol

    foot_unblocked = _ray_misses_sphere(foot[None] + up * 1e-3, dirs, centre, r_sphere)[0]
    table_ratio = (foot_unblocked * x).mean() / x.mean()
    table_tol = 4 * np.std(x * (foot_unblocked - table_ratio)) / (x.mean() * np.sqrt(x.size))
    assert abs(table_ratio - (1 - (r_sphere / d_centre) ** 2)) < table_tol

    ratio_img = frame.composite[patch][..., 1] / capture.color[patch][..., 1]
    mean_dev, tol = mean_and_tolerance(ratio_img.ravel() - (1 - expected_blocked))
    assert abs(mean_dev) < tol


def test_virtual_point_projects_where_intrinsics_say():
    """A fronto-parallel virtual square projects to a square whose coverage centroid is the
    image of its centre, fx x / z + cx, fy y / z + cy, within 0.05 px (16 primary samples
    over ~20 x 20 pixels: the centroid's sampling error is ~0.01 px)."""
    intr = Intrinsics(50.0, 52.0, 19.3, 14.6)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    centre = np.array([0.13, -0.07, 1.5])
    quad = rectangle(centre, (0.12, 0.1), rotate=(0, 180, 0))
    r = Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=16, secondary=1)))
    coverage = 1 - r.render(seed=0, filtered=False).buffers.M
    v, u = np.mgrid[0:30, 0:40]
    centroid = np.array([(coverage * u).sum(), (coverage * v).sum()]) / coverage.sum()
    expected = np.array(intr.project(*centre))
    assert np.all(np.abs(centroid - expected) < 0.05)


def test_silhouette_mask_values():
    """A quad edge through the centres of column 26: 2 x 2 stratified primary samples put
    exactly two strata of that column on either side (M = 0.5), the columns left of it real
    (1), right of it virtual (0)."""
    intr = Intrinsics(40.0, 40.0, 20.0, 15.0)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    z, edge_col = 1.0, 26
    x_edge = (edge_col - intr.cx) / intr.fx * z
    quad = rectangle([x_edge + 1.0, 0, z], (1.0, 1.0), rotate=(0, 180, 0))
    m = (
        Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=4, secondary=1)))
        .render(filtered=False)
        .buffers.M
    )
    rows = slice(5, 25)
    assert np.all(m[rows, :edge_col] == 1.0)
    assert np.all(m[rows, edge_col] == 0.5)
    assert np.all(m[rows, edge_col + 1 :] == 0.0)


def test_real_fraction_pools_primary_and_footprint_samples_without_bias():
    """A virtual quad's edge 0.3 pixels right of a column's centre: the column is 80 % real.
    M (4 primary samples) and real_fraction (+16 footprint samples) are both unbiased over
    16 seeds x 20 rows (4 standard errors); the pooled one's variance is what its strata
    predict (k x k strata: only the stratum column holding the edge varies, k strata of
    Bernoulli(q)), within 0.5-1.5x (320 draws: the sample variance's standard error is ~8 %,
    1.5x that for these non-Gaussian draws, 4 of them either side), and below a quarter of
    M's. Away from the edge both are exact."""
    intr = Intrinsics(40.0, 40.0, 20.0, 15.0)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    z, edge_col, edge_frac = 1.0, 26, 0.3
    x_edge = (edge_col + edge_frac - intr.cx) / intr.fx * z
    quad = rectangle([x_edge + 1.0, 0, z], (1.0, 1.0), rotate=(0, 180, 0))
    r = Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=4, secondary=1)))
    rows = slice(5, 25)
    frames = [r.render(seed=s, filtered=False).buffers for s in range(16)]
    m = np.array([b.M[rows, edge_col] for b in frames])
    cover = np.array([b.real_fraction[rows, edge_col] for b in frames])
    real = 0.5 + edge_frac
    for x in (m, cover):
        mean_dev, tol = mean_and_tolerance(x - real)
        assert abs(mean_dev) < tol

    def strata_variance(k_side):
        q = ((0.5 + edge_frac) * k_side) % 1.0
        return k_side * q * (1 - q)

    pooled_var = (strata_variance(2) + strata_variance(4)) / (4 + FOOTPRINT_SAMPLES) ** 2
    assert 0.5 * pooled_var < cover.var(ddof=1) < 1.5 * pooled_var < 0.25 * strata_variance(2) / 4**2
    assert all(
        np.all(b.real_fraction[rows, :edge_col] == 1) and np.all(b.real_fraction[rows, edge_col + 1 :] == 0)
        for b in frames
    )


def test_virtual_albedo_averages_footprint_samples_over_the_pixel(tmp_path):
    """k_V at pixels cut by a texture's black / white edge: unbiased for the texture's box
    average over the pixel (4 standard errors over 16 seeds x 20 rows), with the spread of
    the 4 primary plus 16 footprint samples: a k x k stratified estimate's variance is the
    sum over its strata of the variance of k(x) over each, over (number of samples)^2;
    within 0.5-1.5x (as for real_fraction) and below a quarter of the primary samples' own."""
    import imageio.v3 as iio

    texels = 256  # 3.2 texels per pixel: the bilinear ramp is a third of a pixel wide
    texture = np.zeros((8, texels, 3), np.uint8)
    texture[:, texels // 2 :] = 255  # sRGB 0 / 255 decode to linear 0 / 1
    iio.imwrite(tmp_path / "edge.png", texture)
    intr = Intrinsics(40.0, 40.0, 20.0, 15.0)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    z, edge_col, edge_frac = 1.0, 23, 0.3
    x_edge = (edge_col + edge_frac - intr.cx) / intr.fx * z
    quad = rectangle([x_edge, 0.0, z], (1.0, 1.0), rotate=(0, 180, 0), texture=str(tmp_path / "edge.png"))
    r = Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=4, secondary=1)))
    rows = slice(5, 25)
    k = np.array([r.render(seed=s, filtered=False).buffers.k_V[rows, edge_col, 0] for s in range(16)])

    half_texel = 1.0 / texels  # the quad is 2 m wide
    x = (edge_col + (np.arange(20000) + 0.5) / 20000 - 0.5 - intr.cx) / intr.fx * z
    expected = np.clip((x_edge + half_texel - x) / (2 * half_texel), 0.0, 1.0).mean()
    mean_dev, tol = mean_and_tolerance(k - expected)
    assert abs(mean_dev) < tol

    def strata_variance(k_side):
        xs = (np.arange(20000) + 0.5) / 20000
        total = 0.0
        for col in range(k_side):
            x = (edge_col - 0.5 + (col + xs) / k_side - intr.cx) / intr.fx * z
            albedo = np.clip((x_edge + half_texel - x) / (2 * half_texel), 0.0, 1.0)
            total += k_side * albedo.var()
        return total

    pooled_var = (strata_variance(2) + strata_variance(4)) / (4 + FOOTPRINT_SAMPLES) ** 2
    primary_var = strata_variance(2) / 4**2
    assert 0.5 * pooled_var < k.var(ddof=1) < 1.5 * pooled_var < 0.25 * primary_var


def half_sky(radiance: float = 1.0, size=(32, 64)):
    """Radiance L above the horizon, 0 below (the rows of the upper half: theta < pi / 2
    exactly). A real floor then blocks nothing the map sends, wherever the march sees it."""
    img = np.zeros((*size, 3), np.float32)
    img[: size[0] // 2] = radiance
    return make_environment(img)


def test_virtual_to_real_bounce_is_the_form_factor_of_the_virtual_wall():
    """A red virtual wall (albedo rho, 0.8 x 0.5 m) standing on a real floor under a sky of
    radiance L above the horizon: its front receives E_w = pi L / 2 (a vertical surface
    sees the upper half of its hemisphere; the table's estimate of it within its bound),
    so it leaves rho E_w / pi towards the floor, and a floor point p receives
    E_ind_rv(p) = rho E_w F(p), F the point-to-rectangle form factor (Lambert's contour
    integral). The real-only scene has nothing to bounce (E_ind_r = 0 exactly).

    The tolerance is derived from the estimator: one indirect sample is X = rho Y [the
    cosine-sampled ray hits the wall], Y = L_k cos_k / pdf_k for the table entry k that
    shades the hit, so E[X] = rho F E[Y] and Var X = rho^2 (F E[Y^2] - F^2 E[Y]^2) (E[Y],
    E[Y^2] over the table); a pixel averages 256 of them (stratified: less); the mean over
    the pixels in front of the wall (F > 0.02) is within 4 of its standard errors, which
    is below 5 % of the expected value (the check sees a 5 % error in the amount)."""
    intr = Intrinsics(40.0, 40.0, 23.5, 17.5)
    # A black floor sends the wall no bounce light of its own (tested apart, below).
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50), color=(0, 0, 0))
    foot = camera_point(capture, 24, 18)
    half, rho = (0.4, 0.25), np.array([0.9, 0.05, 0.05])
    centre = np.array([0.0, FLOOR_Y - half[1], foot[2] + 0.15])
    wall = rectangle(centre, half, albedo=tuple(rho), rotate=(0, 180, 0))  # facing the camera (-z)
    aa, secondary = 4, 64
    r = Renderer(Scene(capture, half_sky(), [wall], TraceSettings(aa=aa, secondary=secondary)))
    b = r.render(seed=1, filtered=False).buffers
    assert np.all(b.E_ind_r == 0)

    front = np.array([0.0, 0.0, -1.0])
    _, y = table_cosine_terms(r.table, front)
    e_wall, e_wall2 = y.mean(), np.mean(y**2)
    assert abs(e_wall - np.pi / 2) < table_bound(y)
    on_wall = b.M == 0
    assert on_wall.sum() > 100
    mean, tol = mean_and_tolerance(b.E_dir_v[on_wall][:, 0])  # the wall's own irradiance, too
    assert abs(mean - e_wall) < tol

    corners = np.array(
        [centre + np.array([sx * half[0], sy * half[1], 0.0]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    )
    up = np.array([0.0, -1.0, 0.0])
    ahead = (b.M == 1) & (b.position[..., 2] < centre[2] - 0.03) & (np.abs(b.position[..., 0]) < 0.5)
    p = offset_origin(b.position[ahead], up, np.linalg.norm(b.position[ahead], axis=-1))
    f = np.array([polygon_form_factor(q, up, corners) for q in p])
    keep = f > 0.02
    assert keep.sum() > 300
    f = f[keep, None]
    expected = rho * e_wall * f
    variance = rho**2 * (f * e_wall2 - f**2 * e_wall**2) / (aa * secondary)
    deviation = (b.E_ind_rv[ahead][keep] - expected).sum(axis=0)
    tolerance = 4 * np.sqrt(variance.sum(axis=0))
    assert np.all(tolerance < 0.05 * expected.sum(axis=0))
    assert np.all(np.abs(deviation) < tolerance), (deviation / expected.sum(axis=0), tolerance / expected.sum(axis=0))


def test_real_to_virtual_bounce_is_the_form_factor_of_the_wall_the_march_sees():
    """A white virtual fin standing out of a red real wall (fronto-parallel, z = 1.5 m), its
    side facing the camera: a fin point q receives E_ind_v(q) = pi L_wall P(q), P the
    cosine-weighted share of its directions whose ray the march returns as a wall hit (a
    Lambertian surface of radiance L_wall over a set of directions of form factor P; L_wall
    = L_cam / exposure). The wall's depth is constant, so the march is exact
    (test_realworld): a ray is a hit iff its first step behind z_far lies inside the image
    (the frustum is convex, so the steps before it are inside too), which a 128 x 128
    stratified grid of cosine-distributed directions integrates per pixel (0.5 % for its
    quadrature). P is below the form factor of the whole in-image wall, F (the image's
    footprint, clipped to q's side): a crossing step that lands outside the image is a miss
    (the screen-space limit; here P / F ~ 0.9).

    Tolerance, as for the other direction: one sample is X = pi L_wall [hit], Var X =
    pi^2 L_wall^2 P (1 - P), 256 a pixel; 4 standard errors of the mean over the fin's
    pixels, plus the quadrature's 0.5 %, below 5 % of the expected value."""
    import mitsuba as mi

    w, h, f, depth = 64, 48, 60.0, 1.5
    intr = Intrinsics(f, f, (w - 1) / 2, (h - 1) / 2)
    l_wall = np.array([0.6, 0.05, 0.05])
    capture = plane_capture([0, 0, depth], [0, 0, -1], intr, w, h, color=tuple(l_wall))
    x0, z0, half_y = 0.3, 0.6, 0.2
    fin = rectangle([x0, 0.0, (z0 + depth) / 2], ((depth - z0) / 2, half_y), rotate=(0, -90, 0))  # plane x = x0
    aa, secondary = 4, 64
    march_only = GeometrySettings("screen", extend_planes=False)  # the paper's march, which this test integrates
    # The plate's radiance at the hits (the fin's shadow on the wall is test_bounce's).
    settings = TraceSettings(aa=aa, secondary=secondary, shadowed_bounce=False)
    r = Renderer(Scene(capture, constant_environment(), [fin], settings, geometry=march_only))
    b = r.render(seed=1, filtered=False).buffers
    on_fin = b.M == 0
    assert on_fin.sum() > 300
    n_fin = np.array([-1.0, 0.0, 0.0])
    assert np.allclose(b.normal[on_fin], n_fin, atol=1e-5)
    q = offset_origin(b.position[on_fin], n_fin, np.linalg.norm(b.position[on_fin], axis=-1))

    # The cosine-distributed directions about n_fin (a stratified grid), in the world frame.
    k = 128
    u1, u2 = np.meshgrid((np.arange(k) + 0.5) / k, (np.arange(k) + 0.5) / k)
    local = np.array(mi.warp.square_to_cosine_hemisphere(mi.Point2f(u1.ravel(), u2.ravel()))).T
    d = np.array(
        mi.Frame3f(mi.Vector3f(*map(float, n_fin))).to_world(mi.Vector3f(local.T.astype(np.float32)))
    ).T.astype(float)
    assert np.allclose(d @ n_fin, local[:, 2], atol=1e-6)
    s = r.realmap.settings
    z_far = float(np.array(r.realmap.z_far)[0])
    ts = [np.float32(s.t_start_m)]
    for _ in range(s.steps - 1):
        ts.append(ts[-1] * np.float32(s.growth))
    ts = np.array(ts, np.float64)
    share = np.empty(len(q))
    for i, o in enumerate(q):
        with np.errstate(divide="ignore", invalid="ignore"):
            t_cross = np.where(d[:, 2] > 0, (z_far - o[2]) / d[:, 2], np.inf)
        step = np.searchsorted(ts, t_cross, side="right")  # the first step behind z_far
        ok = step < s.steps
        p = o + ts[np.minimum(step, s.steps - 1), None] * d
        u, v = intr.project(p[:, 0], p[:, 1], p[:, 2])
        inside = (np.round(u) >= 0) & (np.round(u) < w) & (np.round(v) >= 0) & (np.round(v) < h)
        share[i] = np.mean(ok & inside)

    footprint = image_footprint(intr, np.eye(4), w, h, [0, 0, depth], np.array([0.0, 0.0, -1.0]))
    form_factor = np.array([polygon_form_factor(o, n_fin, clip_polygon(footprint, n_fin, o)) for o in q])
    assert np.all(share <= form_factor + 0.01) and 0.8 < share.sum() / form_factor.sum() < 1.0

    expected = np.pi * l_wall * share[:, None]
    variance = (np.pi * l_wall) ** 2 * (share * (1 - share))[:, None] / (aa * secondary)
    deviation = (b.E_ind_v[on_fin] - expected).sum(axis=0)
    tolerance = 4 * np.sqrt(variance.sum(axis=0)) + 0.005 * expected.sum(axis=0)
    assert np.all(tolerance < 0.05 * expected.sum(axis=0))
    assert np.all(np.abs(deviation) < tolerance), (deviation / expected.sum(axis=0), tolerance / expected.sum(axis=0))


def test_a_virtual_hit_passes_on_the_light_the_real_floor_bounces_to_it():
    """A ball floating 5 cm above a green real floor under a sky of radiance L above the
    horizon only, hit from below at its lowest point p (normal straight down): no sky
    reaches p, so the radiance it sends back (``shade_virtual_hit``, the shading of a
    virtual indirect hit) is all bounce light, k_d L_floor F, F the form factor from p of
    the floor the image shows (its footprint; L_floor = L_cam / exposure). A hit shaded by
    its direct light alone sends 0.

    Tolerance: one sample is k_d L_floor [the cosine-sampled ray meets the floor], Var =
    (k_d L_floor)^2 F (1 - F); 4 standard errors of the mean of 4096 plus 1 % of the
    expectation for the footprint's edge (pixel edges against the mesh's pixel centres)."""
    import drjit as dr
    import mitsuba as mi

    from mixray.render.tracer.sampling import rng_stream
    from mixray.render.tracer.secondary import HitLight, shade_virtual_hit

    w, h = 48, 36
    intr = Intrinsics(40.0, 40.0, (w - 1) / 2, (h - 1) / 2)
    l_floor = np.array([0.1, 0.5, 0.1])
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, w, h, cam_to_world=pitched_pose(50), color=l_floor)
    foot = camera_point(capture, w / 2, h / 2)
    gap, radius, k_d = 0.05, 0.1, np.array([0.8, 0.6, 0.4])
    up = np.array([0.0, -1.0, 0.0])
    ball = sphere(foot + (gap + radius) * up, radius, tuple(k_d))
    r = Renderer(Scene(capture, half_sky(), [ball], TraceSettings(aa=4, secondary=4)))
    n = 4096
    start = foot + 0.02 * up  # between the floor and the ball
    ray = mi.Ray3f(mi.Point3f(*(dr.full(mi.Float, float(c), n) for c in start)), mi.Vector3f(*map(float, up)))
    rng = rng_stream(dr.arange(mi.UInt32, n), 7, 0x7E57)
    light = HitLight(*r.trace_scene.env.draw(rng), mi.Point2f(rng.next_float32(), rng.next_float32()))
    scene = r.trace_scene
    radiance = np.array(shade_virtual_hit(ray, scene.real_world(), scene.virtual, light)).T
    direct_only = np.array(shade_virtual_hit(ray, scene.real_world(), scene.virtual, replace(light, u_bounce=None)))
    assert np.all(direct_only == 0)  # no sky reaches p

    p = offset_origin(foot + gap * up, -up, np.array(gap - 0.02))
    footprint = image_footprint(intr, capture.cam_to_world, w, h, [0, FLOOR_Y, 0], up)
    form_factor = polygon_form_factor(p, -up, footprint)
    assert form_factor > 0.9
    expected = k_d * l_floor * form_factor
    tolerance = 4 * k_d * l_floor * np.sqrt(form_factor * (1 - form_factor) / n) + 0.01 * expected
    assert np.all(np.abs(radiance.mean(axis=0) - expected) < tolerance), (radiance.mean(axis=0), expected)


def ball_over_floor(capture, radius: float, settings: TraceSettings) -> Scene:
    """A grey virtual ball (albedo 0.5) centred 20 cm above the floor point seen at the
    image centre, under a constant sky."""
    foot = camera_point(capture, 24, 18)
    return Scene(capture, constant_environment(), [sphere(foot + [0, -0.2, 0], radius, (0.5, 0.5, 0.5))], settings)


def test_same_seed_same_buffers(floor_scene_parts):
    """The tracer is deterministic per seed (every buffer bit-identical from two renderers)
    and another seed gives other samples."""
    scene = ball_over_floor(floor_scene_parts[0], 0.1, TraceSettings(aa=4, secondary=4))
    a = Renderer(scene).render(seed=5, filtered=False).buffers.as_dict()
    b = Renderer(scene).render(seed=5, filtered=False).buffers.as_dict()
    c = Renderer(scene).render(seed=6, filtered=False).buffers.as_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["E_dir_rv"], c["E_dir_rv"])


@pytest.mark.parametrize("aa", [1, 3, 4])
def test_mask_is_fraction_of_primary_samples(aa, floor_scene_parts):
    """M takes the values k / aa only (for 1, 3 (not a square: random positions) and 4
    primary samples), and both 0 and 1 occur around a sphere on the floor."""
    scene = ball_over_floor(floor_scene_parts[0], 0.15, TraceSettings(aa=aa, secondary=2))
    m = Renderer(scene).render(filtered=False).buffers.M
    assert set(np.unique(np.round(m * aa, 5))) <= set(range(aa + 1))
    assert (m == 0).any() and (m == 1).any()


def phong_lobe_albedo(cos_view, exponent, n_theta=300, n_phi=600):
    """Integral over the hemisphere of (n + 2) / (2 pi) cos^n(alpha) cos(theta), alpha to the
    mirror direction of a view at cos(theta_o) = ``cos_view`` (an array): by symmetry a
    function of theta_o alone. Midpoint rule in (theta, phi) about the normal (relative error
    ~1e-4 for these lobes)."""
    t = (np.arange(n_theta) + 0.5) * (np.pi / 2) / n_theta
    p = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    tt, pp = (x.ravel() for x in np.meshgrid(t, p, indexing="ij"))
    w = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], -1)
    weight = np.cos(tt) * np.sin(tt) * (np.pi / 2 / n_theta) * (2 * np.pi / n_phi)
    cos_view = np.atleast_1d(np.asarray(cos_view, float))
    mirror = np.stack([np.sqrt(1 - cos_view**2), np.zeros_like(cos_view), cos_view], -1)
    out = np.empty(len(cos_view))
    for i in range(0, len(out), 16):
        lobe = np.maximum(mirror[i : i + 16] @ w.T, 0) ** exponent
        out[i : i + 16] = (exponent + 2) / (2 * np.pi) * (lobe @ weight)
    return out


def test_phong_sphere_under_a_white_furnace_has_its_analytic_radiance():
    """A Phong sphere (k_d = 0.3, k_s = 0.5, n = 4) under a white environment of radiance L,
    nothing else in reach: per pixel, the diffuse part k_V E_v / pi must be k_d L (E_dir_v is
    unbiased for the table's irradiance at the pixel's normal, 4 standard errors over the
    121 pixels; that is pi L within the table's bound; k_V is k_d exactly; a convex sphere
    gets no bounce light), the glossy part L_glossy must be k_s L a(theta_o), a the lobe's
    directional albedo (1 at normal incidence: the lobe is energy-normalised). The composite
    of these unfiltered buffers is then L (k_d + k_s a) within 4 standard errors + 0.3 % (the
    pixel-mean normal stands for 4 jittered ones) + the table's own error at these normals
    (below its i.i.d. bound and below 1 %, as in the furnace test). The glossy control
    variate (the same samples unoccluded) is L_glossy itself, nothing is reflected from the
    scene, and its expectation k_s n . V(r) = k_s cos(theta_o) (GlossyMap quadrature 0.5 %,
    test_filter; pixel-mean normal 0.3 %: 1 %)."""
    k_d, k_s, exponent, radiance = 0.3, 0.5, 4.0, 1.0
    intr = Intrinsics(40.0, 40.0, 16.0, 16.0)
    capture = plane_capture([0, 0, 50.0], [0, 0, -1], intr, 32, 32)  # beyond the march's reach
    ball = VirtualObject.single(
        {"type": "sphere", "center": [0, 0, 3.0], "radius": 1.0},
        Material(type="phong", albedo=(k_d,) * 3, exponent=exponent, specular=(k_s,) * 3),
    )
    march_only = GeometrySettings(
        "screen", extend_planes=False
    )  # the wall stays out of reach (the depth mesh would not)
    scene = Scene(capture, constant_environment((radiance,) * 3), [ball], TraceSettings(aa=4, secondary=128))
    r = Renderer(replace(scene, geometry=march_only))
    frame = r.render(seed=4, filtered=False)
    b = frame.buffers
    patch = (slice(11, 22), slice(11, 22))  # normals within ~20 degrees of the view
    assert np.all(b.M[patch] == 0)
    assert np.allclose(b.k_V[patch], k_d, rtol=1e-6)
    assert np.all(b.E_ind_v[patch] == 0)

    normals = b.normal[patch].reshape(-1, 3)
    wo = -b.position[patch].reshape(-1, 3)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    cos_o = np.sum(normals * wo, axis=1)
    dirs, rad, pdf = r.table.to_numpy()
    per_sample = rad[:, 0] * np.maximum(normals @ dirs.T, 0) / pdf  # pixels x table entries
    expected_e = per_sample.mean(axis=1)
    mean_dev, tol = mean_and_tolerance(b.E_dir_v[patch][..., 1].ravel() - expected_e)
    assert abs(mean_dev) < tol
    table_error = float(np.max(np.abs(expected_e / (np.pi * radiance) - 1)))
    table_tol = float(np.max(4 * per_sample.std(axis=1) / np.sqrt(r.table.size) / expected_e))
    assert table_error < min(table_tol, 0.01)  # its i.i.d. bound (8 %), and 1 % as it is stratified

    albedo = phong_lobe_albedo(cos_o, exponent)
    assert phong_lobe_albedo(1.0, exponent)[0] == pytest.approx(1, abs=1e-4)
    glossy = b.L_glossy[patch].reshape(-1, 3)[:, 1]
    mean, tol = mean_and_tolerance(glossy / (k_s * radiance * albedo) - 1)
    assert tol < 0.05  # the check has the power to see a 5 % error
    assert abs(mean) < tol + 0.003

    analytic = radiance * (k_d + k_s * albedo)
    composite = frame.composite[patch].reshape(-1, 3)[:, 1]
    assert np.allclose(composite, k_d / np.pi * b.E_dir_v[patch][..., 1].ravel() + glossy, rtol=1e-5)
    mean, tol = mean_and_tolerance(composite / analytic - 1)
    assert abs(mean) < tol + 0.003 + table_error

    assert np.allclose(b.L_glossy_free, b.L_glossy, rtol=1e-6, atol=0)
    assert not np.any(b.L_glossy_scene)
    assert np.allclose(b.L_glossy_expected[patch].reshape(-1, 3)[:, 1], k_s * cos_o, rtol=0.01)


def test_sun_irradiance_of_an_unoccluded_floor_has_no_count_noise(sunny_floor):
    """Every pixel draws the same number of its 16 samples from the sun, round(P_sun 16) (the
    split table's whole strata, read through the tracer's own stratification), so E_sun has
    no count noise: what is left is the cosine and sin(theta) across the 0.7-degree texel,
    +-0.6 %, where a count off by one would be 20 %; 96 % of the pixels within 1 % (the
    bottom row but one, 3 % of them, has one shadow ray stopped by the march at the image's
    border). The sky's part is the rest of E_dir: pi L_sky for an unoccluded floor, within 4
    standard errors of the mean over the 1728 pixels."""
    import drjit as dr
    import mitsuba as mi

    from mixray.render.tracer.sampling import SEED_SECONDARY, interleaved_strata, rng_stream

    r, f = sunny_floor
    h, w = f.buffers.M.shape
    lanes = h * w * 16
    lane = dr.arange(mi.UInt32, lanes)
    u_env, _, _ = interleaved_strata(
        lane // 16, (lane % 4) * 4 + (lane // 4) % 4, 16, w, 3, rng_stream(lane, 3, SEED_SECONDARY)
    )
    _, radiance, _ = r.table.to_numpy()
    entry = np.minimum((np.asarray(u_env) * r.table.size).astype(int), r.table.size - 1)
    sun_samples = (radiance @ LUMINANCE >= r.sun_luminance)[entry].reshape(-1, 16).sum(axis=1)
    assert np.all(sun_samples == round(P_SUN * 16))
    e_sun = f.buffers.E_sun_r @ LUMINANCE
    expected = SUN_RADIANCE * np.cos(np.pi * (SUN_TEXEL[0] + 0.5) / SUN_MAP_SHAPE[0]) * texel_solid_angle(SUN_TEXEL[0])
    assert np.mean(np.abs(e_sun / expected - 1) < 0.01) > 0.96
    rest = (f.buffers.E_dir_r - f.buffers.E_sun_r) @ LUMINANCE
    assert abs(rest.mean() - np.pi * SUN_SKY) < 4 * rest.std() / np.sqrt(rest.size)
