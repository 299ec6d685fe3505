"""The environment stage (render.environment): the lat-long frame, the importance table and
its sun split, and the supplementary's Sec. 1.1 check of the table."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.environment import (
    LUMINANCE,
    EnvSampler,
    latlong_to_direction,
    load_environment,
    make_environment,
    up_yaw_matrix,
)
from mixray.render.materials import Material
from mixray.render.spectrum import detect_sun
from mixray.render.tracer import TraceSettings
from mixray.render.virtual import VirtualObject

from ..helpers import P_SUN, SUN_POWER, SUN_SKY, demo_file, sun_environment


def test_latlong_frame():
    """The top row is the zenith (-y), the image centre looks along +z, a quarter turn to
    the right (u = 3/4) along +x; the map's zenith goes where up_yaw_matrix puts it."""
    d = np.array(latlong_to_direction(np.array([0.5, 0.5, 0.75]), np.array([0.0, 0.5, 0.5]))).T
    assert np.allclose(d, [[0, -1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-12)
    up = np.array([0.3, 0.2, 0.9])
    assert np.allclose(up_yaw_matrix(up, 25.0) @ [0, -1, 0], up / np.linalg.norm(up))


def test_sampler_pdf_is_the_density_of_its_directions():
    """EnvSampler draws directions with the pdf it reports, so E[L / pdf] over its draws is
    the map's power, integral of L dOmega: for a map with luminance rising towards the
    zenith, within 4 standard errors of 2^16 draws; and ``lookup`` reads the same pdf back
    along the drawn directions (to fp32 rounding; 0.1 % of the draws, those that fp32 puts on
    the next texel's side of an edge, may read that texel's)."""
    import mitsuba as mi

    h, w = 64, 128
    theta = np.pi * (np.arange(h) + 0.5) / h
    radiance = np.repeat((1.5 + np.cos(theta))[:, None, None], w, 1).repeat(3, 2).astype(np.float32)
    sampler = EnvSampler(make_environment(radiance, rotation=(10, 30, 0)))
    n = 1 << 16
    rng = mi.PCG32(n, initstate=7)
    d, l_env, pdf = sampler.draw(rng)
    x = np.array(l_env)[0] / np.array(pdf)
    power = np.sum((1.5 + np.cos(theta)) * np.sin(theta) * (np.pi / h) * 2 * np.pi)  # per-row quadrature
    assert abs(x.mean() - power) < 4 * x.std() / np.sqrt(n)
    _, pdf_back = sampler.lookup(d)
    assert np.mean(np.isclose(np.array(pdf_back), np.array(pdf), rtol=1e-3)) > 0.999


def test_split_table_gives_the_sun_whole_strata_and_stays_unbiased():
    """A table with the sun split off (sun_luminance): the first round(P_sun 16) / 16 of the
    entries are the sun, the rest none of it, so a pixel's 16 strata hold a fixed number of
    sun samples. Each entry's pdf is the mixture's, so the table's mean of L / pdf is the
    map's power: the sun's entries exactly (1e-3: fp32), the sky's up to sin(theta) within a
    texel, the quadrature error of 4096 draws (1 % is 10 of the sky part's standard errors).
    MIS reads the same density back along each entry's direction."""
    env = sun_environment()
    tau = detect_sun(env.radiance)
    table = EnvSampler(env).table(sun_luminance=tau, strata=16)
    _, radiance, pdf = table.to_numpy()
    lum = radiance @ LUMINANCE
    n_sun = table.size * round(P_SUN * 16) // 16
    assert np.all(lum[:n_sun] >= tau) and np.all(lum[n_sun:] < tau)
    assert np.mean(lum / pdf) == pytest.approx(SUN_POWER + SUN_SKY * 4 * np.pi, rel=0.01)
    assert np.mean(lum[:n_sun] / pdf[:n_sun]) * n_sun / table.size == pytest.approx(SUN_POWER, rel=1e-3)
    _, pdf_lookup = table.lookup(table.direction)
    assert np.allclose(np.asarray(pdf_lookup), pdf, rtol=1e-3)


def _sphere_renderer(env_source):
    intr = Intrinsics(40.0, 40.0, 12.0, 12.0)
    capture = plane_capture([0, 0, 50.0], [0, 0, -1], intr, 24, 24)  # far background wall
    ball = VirtualObject.single(
        {"type": "sphere", "center": [0, 0, 2.0], "radius": 0.5}, Material(albedo=(0.8, 0.8, 0.8))
    )
    env = load_environment(demo_file("brown_photostudio_06_1k.hdr"), rotation=(0, 40, 0))
    return Renderer(Scene(capture, env, [ball], TraceSettings(aa=16, secondary=64)), env_source=env_source)


def test_table_1024spp_matches_fresh_4096spp_within_noise():
    """The supplementary's Sec. 1.1 check, on a diffuse sphere under the studio HDR: a
    4096-entry table is itself one Monte Carlo estimate, so drawing from it adds the
    per-pixel noise of its draws and a fixed error of at most that of a 4096-sample i.i.d.
    estimate. Both are measured from independent renders (two table renders at 1024 spp,
    two fresh ones at 4096): the RMS difference table - fresh is within 1.10 x what they
    explain (the RMS over ~600 x 3 values has a ~2 % sampling error: 5 of them), and the mean
    difference within the table's bound (4 sigma of an i.i.d. 4096-sample estimate) plus 4
    standard errors of the mean over the pixels."""
    table, fresh = _sphere_renderer("table"), _sphere_renderer("fresh")
    a1, a2 = (table.render(seed=s, filtered=False).buffers for s in (1, 4))
    b1, b2 = (fresh.render(seed=s, filtered=False, secondary=256).buffers for s in (2, 3))
    inside = (a1.M == 0) & (a2.M == 0) & (b1.M == 0) & (b2.M == 0)  # on the sphere
    assert inside.sum() > 200
    ea1, ea2, eb1, eb2 = (x.E_dir_v[inside] for x in (a1, a2, b1, b2))
    var_table1024 = np.mean((ea1 - ea2) ** 2) / 2
    var_fresh4096 = np.mean((eb1 - eb2) ** 2) / 2
    rms_ab = np.sqrt(np.mean((ea1 - eb1) ** 2))
    explained = np.sqrt(var_table1024 + 2 * var_fresh4096)
    assert rms_ab < 1.10 * explained, (rms_ab, explained)
    d = (ea1 - eb1).ravel()
    assert abs(d.mean()) < 4 * np.sqrt(var_fresh4096) + 4 * d.std(ddof=1) / np.sqrt(d.size)


@pytest.mark.parametrize("height", [256, 512, 1024])
def test_a_compact_sun_is_found_at_every_map_resolution(height):
    """A disc of 0.8 degrees' radius, inside the rule's 1-degree cone, holding half the power of
    a uniform sky, centred on a texel corner of lat-long maps of 256-1024 rows, each texel
    supersampled 4 x 4: at 256 rows its light spreads over 12 whole texels of 0.7 degrees
    (1.5e-3 sr, more than the cone's 9.6e-4 sr, as the outdoor scene's sun does in its
    512 x 256 probe), and it is still a sun; a disc of 3 degrees' radius (a soft box's size)
    is none at any resolution."""
    from mixray.render.environment import latlong_to_direction

    def sky_with_disc(radius_deg: float) -> np.ndarray:
        h, w = height, 2 * height
        k = 4
        v, u = (np.arange(h * k) + 0.5) / (h * k), (np.arange(w * k) + 0.5) / (w * k)
        uu, vv = np.meshgrid(u, v)
        d = np.stack(latlong_to_direction(uu, vv), -1)
        centre = np.array(latlong_to_direction(np.array(154 / 512), np.array(77 / 256)), float)  # a corner
        inside = d @ centre > np.cos(np.radians(radius_deg))
        cap = 2 * np.pi * (1 - np.cos(np.radians(radius_deg)))
        lum = np.where(inside, 4 * np.pi / cap, 1.0)  # the disc's power: the sky's
        texel = lum.reshape(h, k, w, k).mean(axis=(1, 3)).astype(np.float32)
        return np.repeat(texel[..., None], 3, axis=2)

    assert detect_sun(sky_with_disc(0.8)) is not None
    assert detect_sun(sky_with_disc(3.0)) is None
