"""The filter's demodulators (render.filtering.demodulation): the table's unoccluded
irradiance D(n) and the lobe-filtered environment V(r)."""

from __future__ import annotations

import numpy as np
import pytest

from mixray.backend import ensure_variant
from mixray.render.environment import EnvSampler, constant_environment, latlong_to_direction, load_environment
from mixray.render.filtering.demodulation import GlossyMap, IrradianceMap

from ..helpers import demo_file


@pytest.mark.parametrize("kind", ["studio", "sun"])
def test_irradiance_map_is_the_tables_unoccluded_irradiance(kind):
    """D(n), which the direct buffers are demodulated by, against the table's sum at 2000
    random normals. Bilinear interpolation on the 5.6-degree grid (h = pi / 32) errs by h^2 / 8
    of the peak where D is smooth (0.12 % per axis: 0.3 % allowed) and by up to h / 4 of the
    peak next to a point source's terminator, where the clamped cosine has a kink (2.5 %:
    3 % allowed)."""
    import mitsuba as mi

    ensure_variant()
    if kind == "studio":
        env = load_environment(demo_file("brown_photostudio_06_1k.hdr"))
    else:
        env = constant_environment((0.05, 0.05, 0.05), size=(64, 128))
        env.radiance[20, 30] = 5000.0
    table = EnvSampler(env).table(seed=3)
    d_map = IrradianceMap(table)
    rng = np.random.default_rng(7)
    n = rng.normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dirs, radiance, pdf = table.to_numpy()
    want = np.maximum(n @ dirs.T, 0) @ (radiance / pdf[:, None]) / table.size
    got = d_map(mi.Vector3f(n.T.astype(np.float32)))
    got = np.stack([np.asarray(got[i]) for i in range(3)], -1)
    tolerance = (0.003 if kind == "studio" else 0.03) * want.max()
    assert np.max(np.abs(got - want)) < tolerance


def test_irradiance_map_of_a_split_table_leaves_the_sun_out():
    """With the sun split off (sun_luminance), D(n) is the irradiance of the rest alone: the
    table's entries below the sun's luminance (0.3 % of the peak, as above for a smooth
    map)."""
    import mitsuba as mi

    from mixray.render.environment import LUMINANCE
    from mixray.render.spectrum import detect_sun

    from ..helpers import sun_environment

    ensure_variant()
    env = sun_environment()
    tau = detect_sun(env.radiance)
    table = EnvSampler(env).table(sun_luminance=tau, strata=16)
    d_map = IrradianceMap(table, sun_luminance=tau)
    rng = np.random.default_rng(8)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dirs, radiance, pdf = table.to_numpy()
    rest = (radiance @ LUMINANCE < tau)[:, None]
    want = np.maximum(n @ dirs.T, 0) @ (radiance * rest / pdf[:, None]) / table.size
    got = np.stack([np.asarray(c) for c in d_map(mi.Vector3f(n.T.astype(np.float32)))], -1)
    assert np.max(np.abs(got - want)) < 0.003 * want.max()


def test_glossy_map_is_the_lobe_filtered_environment():
    """n . V(r), the unoccluded glossy radiance the filter demodulates L_glossy by (the
    expectation of its control variate), for a Phong lobe of exponent n (standard deviation
    ~ 1 / sqrt(n) rad) and a normal n. Its errors: the midpoint quadrature over texels of
    size h (h^2 n / 24 per axis, relative) and the grid's bilinear lookup (h^2 n / 8). A
    furnace's first moment is r itself (n . V(r) = n . r for any normal); a real map's, the
    full-resolution sum."""
    import mitsuba as mi

    ensure_variant()
    n = 32.0
    rng = np.random.default_rng(0)
    r = rng.normal(size=(60, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    normals = rng.normal(size=(60, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    probe, normal = (mi.Vector3f(x.T.astype(np.float32)) for x in (r, normals))

    def bound(h_map, h_grid=np.pi / 64):
        return 2 * h_map**2 * n / 24 + h_grid**2 * n / 8

    furnace = np.asarray(GlossyMap(constant_environment(size=(32, 64)), n).with_cosine(probe, normal)[0])
    assert np.max(np.abs(furnace - np.sum(normals * r, axis=1))) < bound(np.pi / 32)

    env = load_environment(demo_file("brown_photostudio_06_1k.hdr"), rotation=(10, 40, 0))
    got = GlossyMap(env, n).with_cosine(probe, normal)
    got = np.stack([np.asarray(got[i]) for i in range(3)], -1)
    h, w = env.radiance.shape[:2]
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    d = np.stack(latlong_to_direction(u.ravel(), v.ravel()), -1) @ np.asarray(env.env_to_world).T
    solid_angle = (np.sin(np.pi * v) * (np.pi / h) * (2 * np.pi / w)).ravel()
    weighted = env.radiance.reshape(-1, 3) * solid_angle[:, None]
    lobe = np.maximum(r @ d.T, 0) ** n
    want = (lobe * (normals @ d.T)) @ weighted * (n + 2) / (2 * np.pi)
    scale = (lobe @ weighted * (n + 2) / (2 * np.pi)).max()
    assert np.max(np.abs(got - want)) < bound(np.pi / 64) * scale
