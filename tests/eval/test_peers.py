"""The Mitsuba peer scenes (eval.peers): the Mitsuba side sees and shades what mixray sees
and shades."""

from __future__ import annotations

import numpy as np
import pytest

from mixray.eval.groundtruth import _trs, camera_pose
from mixray.eval.peers import NEAR_CLIP_M, mitsuba_envmap, mitsuba_sensor, register_phong
from mixray.render.camera import Intrinsics, pixel_centre_rays
from mixray.render.environment import EnvSampler, make_environment
from mixray.render.tracer.sampling import phong_lobe, phong_specular

W, H = 40, 30
INTR = Intrinsics(36.0, 36.0, 19.5, 14.5)


def _render(scene_dict, spp):
    import mitsuba as mi

    return np.array(mi.render(mi.load_dict(scene_dict), spp=spp, seed=1))


def test_sensor_rays_match_our_camera_rays():
    """Mitsuba's distance AOV over a tilted plane, averaged over each pixel, equals the
    distance along our ray through the pixel centre less the near-clip start (a plane's
    distance is smooth, so the box-filtered mean differs from the centre value by
    second-order terms, ~1e-5 here, plus the noise of 256 positions over a 2 %-per-pixel
    slope, 2 % / sqrt(12 x 256) ~ 4e-4 per axis: mean |error| ~ 4e-4); one pixel of
    offset is 2 % off."""
    import mitsuba as mi

    pose = camera_pose(25.0)
    # Normal (0, -0.5, -0.87) rotated 20 degrees about y: slanted in both image axes.
    plane = {"type": "rectangle", "to_world": _trs((0.3, 0.8, 2.5), (150, 20, 0), (20, 20, 1))}
    aov = _render(
        {
            "type": "scene",
            "integrator": {"type": "aov", "aovs": "t:depth"},
            "sensor": mitsuba_sensor(INTR, pose, W, H, 256),
            "plane": plane,
        },
        256,
    )[..., -1]
    o, d, dir_cam_z = pixel_centre_rays(INTR, pose, W, H)
    real = mi.load_dict({"type": "scene", "plane": plane})  # alive until si is evaluated
    si = real.ray_intersect(mi.Ray3f(o, d))
    ours = np.array(si.t - NEAR_CLIP_M / dir_cam_z).reshape(H, W)
    assert np.all(np.isfinite(ours))
    assert np.mean(np.abs(aov / ours - 1)) < 1e-3
    assert np.max(np.abs(aov / np.roll(ours, 1, axis=1) - 1)) > 1e-2  # the test can see one pixel


def test_envmap_orientation_matches_ours():
    """Camera rays that see only the environment: Mitsuba's envmap emitter (bilinear) and
    our lookup (nearest texel) agree to within the interpolation difference of a smooth
    map (half a texel of its steepest slope, 0.013 here, bound 0.03); a mirrored axis
    would differ by up to 1."""
    v, u = np.meshgrid((np.arange(64) + 0.5) / 64, (np.arange(128) + 0.5) / 128, indexing="ij")
    radiance = np.stack(
        [
            1 + 0.5 * np.sin(2 * np.pi * u),
            1 + 0.5 * np.cos(np.pi * v),
            1 + 0.25 * np.sin(2 * np.pi * u + 1) * np.sin(np.pi * v),
        ],
        -1,
    ).astype(np.float32)
    env = make_environment(radiance, rotation=(10, 35, -5))
    pose = camera_pose(-20.0)  # looking up a little: sky and horizon
    theirs = _render(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": 1},
            "sensor": mitsuba_sensor(Intrinsics(12.0, 12.0, 19.5, 14.5), pose, W, H, 16),
            "env": mitsuba_envmap(env),
        },
        16,
    )[..., :3]
    _, d, _ = pixel_centre_rays(Intrinsics(12.0, 12.0, 19.5, 14.5), pose, W, H)
    ours = np.array(EnvSampler(env).eval(d)).T.reshape(H, W, 3)
    assert np.max(np.abs(theirs - ours)) < 0.03


@pytest.fixture(scope="module")
def phong():
    import mitsuba as mi

    register_phong()
    k_d, k_s, n = 0.3, 0.6, 20.0
    bsdf = mi.load_dict(
        {
            "type": "mixray_phong",
            "k_d": {"type": "rgb", "value": [k_d] * 3},
            "k_s": {"type": "rgb", "value": [k_s] * 3},
            "exponent": n,
        }
    )
    return bsdf, k_d, k_s, n


def _interaction(wi, count):
    import drjit as dr
    import mitsuba as mi

    si = dr.zeros(mi.SurfaceInteraction3f, count)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.wi = mi.Vector3f(*(float(c) for c in wi))
    return si


def test_phong_plugin_evaluates_the_tracers_brdf(phong):
    """eval(wo) = (k_d / pi + k_s (n + 2) / (2 pi) cos^n alpha) cos theta_o, the tracer's
    phong_specular and lobe (tracer.sampling.phong_lobe) in Mitsuba's local frame (1e-5)."""
    import drjit as dr
    import mitsuba as mi

    bsdf, k_d, k_s, n = phong
    rng = np.random.default_rng(0)
    count = 512
    wi = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    wo = rng.normal(size=(count, 3))
    wo[:, 2] = np.abs(wo[:, 2])
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wo_mi = mi.Vector3f(*(mi.Float(wo[:, i]) for i in range(3)))
    value = np.array(bsdf.eval(mi.BSDFContext(), _interaction(wi, count), wo_mi))[0]
    lobe, _ = phong_lobe(mi.Vector3f(*(float(c) for c in wi)), mi.Vector3f(0, 0, 1), wo_mi, n)
    expected = (k_d / np.pi + np.array(phong_specular(k_s, n, lobe))) * wo[:, 2]
    dr.eval()
    assert np.allclose(value, expected, rtol=1e-5, atol=1e-7)


def test_phong_plugin_sampling_is_unbiased(phong):
    """Furnace for the sampler: the mean of sample() weights is the directional albedo
    k_d + k_s (n + 2) / (2 pi) * integral of cos^n(alpha) cos(theta) over the hemisphere
    (quadrature), within 4 standard errors of the 2^18 samples."""
    import mitsuba as mi

    bsdf, k_d, k_s, n = phong
    count = 1 << 18
    wi = np.array([0.5, 0.0, np.sqrt(0.75)])
    rng = np.random.default_rng(1)
    u = rng.random((count, 3)).astype(np.float32)
    _, weight = bsdf.sample(
        mi.BSDFContext(),
        _interaction(wi, count),
        mi.Float(u[:, 0]),
        mi.Point2f(mi.Float(u[:, 1]), mi.Float(u[:, 2])),
        True,
    )
    w = np.array(weight)[0]
    # Quadrature over the hemisphere (theta, phi midpoints).
    t, p = np.meshgrid(
        (np.arange(1024) + 0.5) * (np.pi / 2) / 1024, (np.arange(2048) + 0.5) * 2 * np.pi / 2048, indexing="ij"
    )
    d = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)
    mirror = np.array([-wi[0], -wi[1], wi[2]])
    lobe = np.maximum(d @ mirror, 0) ** n
    d_omega = np.sin(t) * (np.pi / 2 / 1024) * (2 * np.pi / 2048)
    albedo = k_d + k_s * (n + 2) / (2 * np.pi) * np.sum(lobe * np.cos(t) * d_omega)
    assert abs(w.mean() - albedo) < 4 * w.std() / np.sqrt(count), (w.mean(), albedo)


def test_peer_scene_shades_the_depth_mesh_with_the_given_albedo():
    """The one peer builder (eval.peers.peer_scene) on a wall filling the view at 2 m under a
    uniform environment of radiance 1: a diffuse plane sees the whole upper hemisphere and
    nothing of itself, so its radiance is exactly its albedo (0.3, 0.5, 0.7), to the noise
    of the mean of 16 spp over the 38 x 28 inner pixels (0.1 %; the mesh's vertices are the
    pixel centres, so the outer half pixel sees the sky); with ``objects`` a black sphere in
    front darkens its pixels, and ``objects=False`` leaves it out."""
    from mixray.eval.peers import peer_scene
    from mixray.eval.synthetic import plane_capture
    from mixray.io.scene_file import Scene

    from ..helpers import sphere

    capture = plane_capture((0, 0, 2.0), (0, 0, -1.0), INTR, W, H)
    env = make_environment(np.ones((16, 32, 3), np.float32))
    scene = Scene(capture=capture, environment=env, objects=[sphere((0.0, 0.0, 1.5), 0.2)])
    albedo = np.broadcast_to(np.array([0.3, 0.5, 0.7], np.float32), (H, W, 3))

    import mitsuba as mi

    bare = np.array(mi.render(peer_scene(scene, capture.depth_m, 16, albedo, objects=False), spp=16, seed=2))
    inner = bare[1:-1, 1:-1]
    np.testing.assert_allclose(inner.reshape(-1, 3).mean(0), [0.3, 0.5, 0.7], rtol=2e-3)
    with_sphere = np.array(mi.render(peer_scene(scene, capture.depth_m, 16, albedo), spp=16, seed=2))
    centre = with_sphere[H // 2 - 1 : H // 2 + 1, W // 2 - 1 : W // 2 + 1]
    assert centre.max() < 0.05  # the black sphere (radius 0.2 m at 1.5 m: ~5 px) covers the centre
    np.testing.assert_allclose(with_sphere[2, 2], bare[2, 2], atol=0.05)
