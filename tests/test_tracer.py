"""Analytic checks of the two-mode tracer (Algorithm 1).

Every Monte Carlo comparison is split in two, each with its own error:
* the render against the exact expectation *given the 4096-sample table* (the tolerance is
  4 standard errors of the per-pixel estimates, measured from the independent pixels);
* the table's expectation against the analytic value (4 standard errors of an i.i.d.
  4096-sample estimate; the stratified table is usually much closer).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FLOOR_Y, camera_point, pitched_pose

from mixray import Renderer
from mixray.capture import Intrinsics
from mixray.envmap import constant_environment
from mixray.scene import Scene
from mixray.synthetic import plane_capture
from mixray.tracer import TraceSettings
from mixray.virtual import Material, VirtualObject


def sphere(center, radius, albedo=(0.0, 0.0, 0.0)):
    return VirtualObject({"type": "sphere", "center": list(map(float, center)), "radius": float(radius)},
                         Material(albedo=albedo), name="sphere")


def rectangle(center, half_size, albedo=(0.8, 0.8, 0.8), rotate=(0, 0, 0), texture=None):
    """Mitsuba rectangle [-1, 1]^2 (normal +z) scaled and placed in the world."""
    from mixray.virtual import object_transform

    to_world = object_transform(center, rotate, [half_size[0], half_size[1], 1.0])
    return VirtualObject({"type": "rectangle", "to_world": to_world}, Material(albedo=albedo, texture=texture),
                         name="rectangle")


def mean_and_tolerance(values):
    """Mean of independent per-pixel values and 4 standard errors of it."""
    v = np.asarray(values, np.float64).ravel()
    return v.mean(), 4 * v.std(ddof=1) / np.sqrt(v.size)


def table_cosine_terms(table, normal):
    """X_k = L_k max(0, n.d_k) / pdf_k (luminance-free: radiance is grey here)."""
    dirs, rad, pdf = table.to_numpy()
    return dirs, rad[:, 0] * np.maximum(dirs @ np.asarray(normal, float), 0) / pdf


def test_furnace_unoccluded_plane_gives_pi_L():
    radiance = 1.7
    intr = Intrinsics(30.0, 30.0, 16.0, 12.0)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 32, 24)
    r = Renderer(Scene(capture, constant_environment((radiance,) * 3), [], TraceSettings(aa=4, secondary=16)))
    b = r.render(seed=3, filtered=False).buffers
    # No virtual objects and a plane cannot shadow or light itself.
    assert np.array_equal(b["E_dir_r"], b["E_dir_rv"])
    assert np.all(b["E_ind_r"] == 0) and np.all(b["E_ind_rv"] == 0)
    assert np.all(b["M"] == 1)
    _, x = table_cosine_terms(r.table, [0, 0, -1])
    expected_given_table = x.mean()
    mean, tol = mean_and_tolerance(b["E_dir_r"][..., 1])
    assert abs(mean - expected_given_table) < tol
    table_tol = 4 * x.std() / np.sqrt(x.size)
    assert abs(expected_given_table - np.pi * radiance) < table_tol
    # The stratified table is in fact far closer than its i.i.d. bound.
    assert abs(expected_given_table / (np.pi * radiance) - 1) < 0.01


def _ray_misses_sphere(origins, dirs, center, radius):
    """origins P x 3, dirs K x 3 -> P x K booleans (ray from origin misses the sphere)."""
    oc = center[None, :] - origins  # P x 3
    b = oc @ dirs.T  # P x K, projection of the centre on the ray
    c2 = np.sum(oc * oc, axis=1)[:, None] - b * b
    return ~((b > 0) & (c2 < radius * radius))


def test_sphere_shadow_on_plane_under_constant_environment():
    r_sphere, d_centre = 0.1, 0.2  # (r/d)^2 = 0.25
    intr = Intrinsics(200.0, 200.0, 24.0, 18.0)  # ~7 mm per pixel at the foot
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50))
    foot = camera_point(capture, 24, 18)
    up = np.array([0.0, -1.0, 0.0])
    centre = foot + d_centre * up
    scene = Scene(capture, constant_environment(), [sphere(centre, r_sphere)], TraceSettings(aa=4, secondary=64))
    r = Renderer(scene)
    frame = r.render(seed=11, filtered=False)
    b = frame.buffers
    patch = (slice(15, 22), slice(21, 28))  # 7 x 7 pixels around the foot, all real
    assert np.all(b["M"][patch] == 1)
    assert np.all(b["E_ind_rv"][patch] == 0)  # a black sphere and a plane: no bounce light

    dirs, x = table_cosine_terms(r.table, up)
    pos = b["position"][patch].reshape(-1, 3)
    origins = pos + up * (1e-3 + 1e-3 * np.linalg.norm(pos, axis=1))[:, None]
    unblocked = _ray_misses_sphere(origins, dirs, centre, r_sphere)
    expected_blocked = 1 - (unblocked * x).mean(axis=1) / x.mean()  # per pixel, given the table
    measured_blocked = 1 - (b["E_dir_rv"][patch][..., 1] / b["E_dir_r"][patch][..., 1]).ravel()
    mean_dev, tol = mean_and_tolerance(measured_blocked - expected_blocked)
    assert abs(mean_dev) < tol

    # The table at the foot point against the analytic (r/d)^2 of a cosine-weighted cone.
    foot_unblocked = _ray_misses_sphere(foot[None] + up * 1e-3, dirs, centre, r_sphere)[0]
    table_ratio = (foot_unblocked * x).mean() / x.mean()
    table_tol = 4 * np.std(x * (foot_unblocked - table_ratio)) / (x.mean() * np.sqrt(x.size))
    assert abs(table_ratio - (1 - (r_sphere / d_centre) ** 2)) < table_tol

    # Composite: the plate darkened by the same ratio (differential rendering).
    ratio_img = frame.composite[patch][..., 1] / capture.color[patch][..., 1]
    mean_dev, tol = mean_and_tolerance(ratio_img.ravel() - (1 - expected_blocked))
    assert abs(mean_dev) < tol


def test_virtual_point_projects_where_intrinsics_say():
    intr = Intrinsics(50.0, 52.0, 19.3, 14.6)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    centre = np.array([0.13, -0.07, 1.5])
    quad = rectangle(centre, (0.12, 0.1), rotate=(0, 180, 0))  # faces the camera
    r = Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=16, secondary=1)))
    coverage = 1 - r.render(seed=0, filtered=False).buffers["M"]
    v, u = np.mgrid[0:30, 0:40]
    centroid = np.array([(coverage * u).sum(), (coverage * v).sum()]) / coverage.sum()
    expected = np.array([intr.fx * centre[0] / centre[2] + intr.cx, intr.fy * centre[1] / centre[2] + intr.cy])
    # A fronto-parallel square projects to a square: its centroid is the centre's image.
    assert np.all(np.abs(centroid - expected) < 0.05)


def test_silhouette_mask_values():
    intr = Intrinsics(40.0, 40.0, 20.0, 15.0)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    z, edge_col = 1.0, 26
    x_edge = (edge_col - intr.cx) / intr.fx * z  # left edge through pixel centres of column 26
    quad = rectangle([x_edge + 1.0, 0, z], (1.0, 1.0), rotate=(0, 180, 0))
    m = Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=4, secondary=1))).render(filtered=False).buffers["M"]
    rows = slice(5, 25)  # away from the top/bottom edges (the quad spans +-1 m: beyond the image)
    assert np.all(m[rows, :edge_col] == 1.0)
    # 2 x 2 stratified samples: exactly two strata of the edge column lie on either side.
    assert np.all(m[rows, edge_col] == 0.5)
    assert np.all(m[rows, edge_col + 1:] == 0.0)


def test_coverage_pools_primary_and_coverage_samples_without_bias():
    """A virtual quad's edge 0.3 pixels right of a column's centre: the column is 80 % real.
    M (4 primary samples) and the pooled coverage (+16) are both unbiased; the pooled one's
    spread is what its strata predict, a tenth of M's variance."""
    from mixray.tracer import COVERAGE_SAMPLES

    intr = Intrinsics(40.0, 40.0, 20.0, 15.0)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    z, edge_col, edge_frac = 1.0, 26, 0.3
    x_edge = (edge_col + edge_frac - intr.cx) / intr.fx * z
    quad = rectangle([x_edge + 1.0, 0, z], (1.0, 1.0), rotate=(0, 180, 0))
    r = Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=4, secondary=1)))
    rows = slice(5, 25)
    frames = [r.render(seed=s, filtered=False).buffers for s in range(16)]
    m = np.array([b["M"][rows, edge_col] for b in frames])
    cover = np.array([b["coverage"][rows, edge_col] for b in frames])
    real = 0.5 + edge_frac
    for x in (m, cover):
        mean_dev, tol = mean_and_tolerance(x - real)
        assert abs(mean_dev) < tol
    # k x k strata: only the stratum column holding the edge varies, k strata of Bernoulli(q).
    def strata_variance(k_side):
        q = ((0.5 + edge_frac) * k_side) % 1.0  # real share of that column
        return k_side * q * (1 - q)
    pooled_var = (strata_variance(2) + strata_variance(4)) / (4 + COVERAGE_SAMPLES) ** 2
    assert 0.5 * pooled_var < cover.var(ddof=1) < 1.5 * pooled_var < 0.25 * strata_variance(2) / 4**2
    # Away from the edge both are exact.
    assert all(np.all(b["coverage"][rows, :edge_col] == 1) and np.all(b["coverage"][rows, edge_col + 1:] == 0) for b in frames)


def test_virtual_to_real_colour_bleeding(floor_scene_parts):
    capture, _ = floor_scene_parts
    foot = camera_point(capture, 24, 18)
    # A red wall standing on the floor, 0.2 m behind the imaged centre, facing the camera.
    wall = rectangle(foot + np.array([0, -0.3, 0.2]), (0.6, 0.3), albedo=(0.9, 0.05, 0.05), rotate=(0, 180, 0))
    r = Renderer(Scene(capture, constant_environment(), [wall], TraceSettings(aa=4, secondary=8)))
    b = r.render(seed=1, filtered=False).buffers
    near = (b["M"] == 1) & (np.linalg.norm(b["position"] - foot, axis=-1) < 0.15)
    assert near.sum() > 20
    e_rv, e_r = b["E_ind_rv"][near], b["E_ind_r"][near]
    # The real-only scene has nothing to bounce light from the floor; with the wall it glows red.
    assert np.all(e_r == 0)
    assert e_rv[:, 0].mean() > 5 * e_rv[:, 1].mean() > 0


def test_real_to_virtual_colour_bleeding():
    intr = Intrinsics(60.0, 60.0, 20.0, 15.0)
    capture = plane_capture([0, 0, 1.0], [0, 0, -1], intr, 40, 30, color=(0.6, 0.05, 0.05))
    ball = sphere([0, 0, 0.8], 0.1, albedo=(0.8, 0.8, 0.8))
    b = Renderer(Scene(capture, constant_environment(), [ball], TraceSettings(aa=4, secondary=8))).render(seed=2, filtered=False).buffers
    virt = b["M"] == 0
    assert virt.sum() > 50
    e = b["E_ind_v"][virt]
    # The only bounce light a white ball in front of a red real wall can get is red.
    assert e[:, 0].mean() > 5 * e[:, 1].mean()
    assert e[:, 0].mean() > 0


def test_same_seed_same_buffers(floor_scene_parts):
    capture, _ = floor_scene_parts
    foot = camera_point(capture, 24, 18)
    scene = Scene(capture, constant_environment(), [sphere(foot + [0, -0.2, 0], 0.1, (0.5, 0.5, 0.5))], TraceSettings(aa=4, secondary=4))
    a = Renderer(scene).render(seed=5, filtered=False).buffers
    b = Renderer(scene).render(seed=5, filtered=False).buffers
    c = Renderer(scene).render(seed=6, filtered=False).buffers
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(a["E_dir_rv"], c["E_dir_rv"])


@pytest.mark.parametrize("aa", [1, 3, 4])
def test_mask_is_fraction_of_primary_samples(aa, floor_scene_parts):
    capture, _ = floor_scene_parts
    foot = camera_point(capture, 24, 18)
    scene = Scene(capture, constant_environment(), [sphere(foot + [0, -0.2, 0], 0.15, (0.5, 0.5, 0.5))], TraceSettings(aa=aa, secondary=2))
    m = Renderer(scene).render(filtered=False).buffers["M"]
    assert set(np.unique(np.round(m * aa, 5))) <= set(range(aa + 1))
    assert (m == 0).any() and (m == 1).any()


def _phong_lobe_albedo(normal, wo, exponent, n_theta=600, n_phi=1200):
    """Integral over the hemisphere of (n+2)/(2 pi) cos^n(alpha) cos(theta): midpoint rule
    in (theta, phi) about the normal (relative error ~1e-5 for these lobes)."""
    t = (np.arange(n_theta) + 0.5) * (np.pi / 2) / n_theta
    p = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    tt, pp = np.meshgrid(t, p, indexing="ij")
    a = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(normal, a)
    x /= np.linalg.norm(x)
    y = np.cross(normal, x)
    w = (np.sin(tt) * np.cos(pp))[..., None] * x + (np.sin(tt) * np.sin(pp))[..., None] * y + np.cos(tt)[..., None] * normal
    r = 2 * (normal @ wo) * normal - wo
    f = (exponent + 2) / (2 * np.pi) * np.maximum(w @ r, 0) ** exponent * np.cos(tt) * np.sin(tt)
    return f.sum() * (np.pi / 2 / n_theta) * (2 * np.pi / n_phi)


def test_glossy_furnace_phong_sphere():
    """A k_d = 0, k_s = 0.5 Phong sphere under a white environment reflects k_s L times the
    lobe's directional albedo (1 at normal incidence: the lobe is energy-normalised)."""
    k_s, exponent = 0.5, 4.0
    intr = Intrinsics(40.0, 40.0, 16.0, 16.0)
    capture = plane_capture([0, 0, 50.0], [0, 0, -1], intr, 32, 32)  # beyond the march's reach
    ball = VirtualObject({"type": "sphere", "center": [0, 0, 3.0], "radius": 1.0},
                         Material(type="phong", albedo=(0.0, 0.0, 0.0), exponent=exponent, specular=(k_s,) * 3))
    r = Renderer(Scene(capture, constant_environment(), [ball], TraceSettings(aa=4, secondary=128)))
    b = r.render(seed=4, filtered=False).buffers
    patch = (slice(11, 22), slice(11, 22))  # normals within ~20 degrees of the view
    assert np.all(b["M"][patch] == 0)
    assert np.all(b["E_dir_v"][patch] == 0) or np.allclose(b["k_V"][patch], 0)
    ratios = []
    for n_, p_ in zip(b["normal"][patch].reshape(-1, 3), b["position"][patch].reshape(-1, 3)):
        wo = -p_ / np.linalg.norm(p_)
        ratios.append(b["L_glossy"][patch].reshape(-1, 3)[len(ratios), 1] / (k_s * _phong_lobe_albedo(n_, wo, exponent)))
    mean, tol = mean_and_tolerance(np.array(ratios) - 1)
    assert tol < 0.05  # the check has the power to see a 5 % error
    assert abs(mean) < tol + 0.003  # + 0.3 %: the pixel-mean normal stands for 4 jittered ones
    assert _phong_lobe_albedo(np.array([0, 0, -1.0]), np.array([0, 0, -1.0]), exponent) == pytest.approx(1, abs=1e-4)
    # Nothing is in the way and there is nothing to reflect: the filter's control variate,
    # the same samples unoccluded, is L_glossy itself.
    assert np.allclose(b["L_glossy_free"], b["L_glossy"], rtol=1e-6, atol=0)
    assert not np.any(b["L_glossy_scene"])  # and no part of it reflected from the scene
    # Its expectation, k_s n . V(r) with V(r) = r under a white furnace, is k_s cos(theta_o):
    # to the GlossyMap's quadrature (0.5 %, test_filter) and the pixel-mean normal (0.3 %).
    cos_o = np.array([n_ @ (-p_ / np.linalg.norm(p_)) for n_, p_ in zip(b["normal"][patch].reshape(-1, 3),
                                                                     b["position"][patch].reshape(-1, 3))])
    assert np.allclose(b["L_glossy_expected"][patch].reshape(-1, 3)[:, 1], k_s * cos_o, rtol=0.01)


def test_virtual_albedo_averages_coverage_samples_over_the_pixel(tmp_path):
    """k_V at pixels cut by a texture's black / white edge: unbiased for the texture's box
    average over the pixel, with the spread of the 4 primary plus 16 coverage samples."""
    import imageio.v3 as iio

    from mixray.tracer import COVERAGE_SAMPLES

    texels = 256  # 3.2 texels per pixel: the bilinear ramp is a third of a pixel wide
    texture = np.zeros((8, texels, 3), np.uint8)
    texture[:, texels // 2:] = 255  # sRGB 0 / 255 decode to linear 0 / 1
    iio.imwrite(tmp_path / "edge.png", texture)
    intr = Intrinsics(40.0, 40.0, 20.0, 15.0)
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], intr, 40, 30)
    z, edge_col, edge_frac = 1.0, 23, 0.3  # the edge 0.3 pixels right of column 23's centre
    x_edge = (edge_col + edge_frac - intr.cx) / intr.fx * z
    # Facing the camera (rotated about y), so u = (1 - (x - x_edge)) / 2: white left of the edge.
    quad = rectangle([x_edge, 0.0, z], (1.0, 1.0), rotate=(0, 180, 0), texture=str(tmp_path / "edge.png"))
    r = Renderer(Scene(capture, constant_environment(), [quad], TraceSettings(aa=4, secondary=1)))
    rows = slice(5, 25)
    k = np.array([r.render(seed=s, filtered=False).buffers["k_V"][rows, edge_col, 0] for s in range(16)])

    # The box average: white below x_edge - half a texel, black above, linear in between.
    half_texel = 1.0 / texels  # the quad is 2 m wide
    x = (edge_col + (np.arange(20000) + 0.5) / 20000 - 0.5 - intr.cx) / intr.fx * z
    expected = np.clip((x_edge + half_texel - x) / (2 * half_texel), 0.0, 1.0).mean()
    mean_dev, tol = mean_and_tolerance(k - expected)
    assert abs(mean_dev) < tol
    # Per frame: a k x k stratified estimate's variance is the sum over its strata of the
    # variance of k(x) over each stratum (x uniform there), over (number of samples)^2.
    def strata_variance(k_side):
        xs = (np.arange(20000) + 0.5) / 20000  # within a stratum column, pixels
        total = 0.0
        for col in range(k_side):
            x = (edge_col - 0.5 + (col + xs) / k_side - intr.cx) / intr.fx * z
            albedo = np.clip((x_edge + half_texel - x) / (2 * half_texel), 0.0, 1.0)
            total += k_side * albedo.var()  # k_side strata per column
        return total
    pooled_var = (strata_variance(2) + strata_variance(4)) / (4 + COVERAGE_SAMPLES) ** 2
    primary_var = strata_variance(2) / 4**2
    # 320 draws: the sample variance's standard error is ~8 % (1.5x for these
    # non-Gaussian draws); 4 of them either side.
    assert 0.5 * pooled_var < k.var(ddof=1) < 1.5 * pooled_var < 0.25 * primary_var
