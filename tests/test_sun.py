"""A sun split off the environment: found by its rule, given a fixed share of each pixel's
samples by the table, and left unfiltered by the filter (filter.bright_threshold)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from mixray import Renderer
from mixray.envmap import LUMINANCE, EnvSampler, constant_environment, load_environment, make_environment
from mixray.filter import SUN_BUFFERS, bright_threshold
from mixray.scene import Scene
from mixray.tracer import TraceSettings

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples", "desk")
SKY, SUN = 0.5, 40000.0  # env radiance units
H, W = 256, 512  # texels of 0.7 degrees: one is a sun
SUN_TEXEL = (42, 300)  # theta = 29.9 degrees from the zenith


def sun_environment():
    radiance = np.full((H, W, 3), SKY, np.float32)
    radiance[SUN_TEXEL] = SUN
    return make_environment(radiance)


def texel_solid_angle(row: int) -> float:
    return float(np.sin(np.pi * (row + 0.5) / H) * (2 * np.pi / W) * (np.pi / H))


SUN_POWER = SUN * texel_solid_angle(SUN_TEXEL[0])  # the sun texel's L dOmega
P_SUN = SUN_POWER / (SUN_POWER + SKY * 4 * np.pi)  # its share of the map's power


def test_the_sun_is_found_and_soft_maps_have_none():
    env = sun_environment()
    tau = bright_threshold(env.radiance)
    assert tau is not None and SKY < tau <= SUN  # only the sun texel is at or above it
    assert bright_threshold(constant_environment().radiance) is None
    # The studio map's bright part is its soft boxes (0.6 of the power over 44 000 texels), no
    # sun; quarry_01's sun is 7 texels.
    assert bright_threshold(load_environment(os.path.join(EXAMPLES, "brown_photostudio_06_1k.hdr")).radiance) is None
    quarry = load_environment(os.path.join(EXAMPLES, "quarry_01_1k.hdr")).radiance
    assert int((quarry @ LUMINANCE >= bright_threshold(quarry)).sum()) == 7


def test_split_table_gives_the_sun_whole_strata_and_stays_unbiased():
    env = sun_environment()
    tau = bright_threshold(env.radiance)
    sampler = EnvSampler(env)
    table = sampler.table(bright_luminance=tau, strata=16)
    _, radiance, pdf = table.to_numpy()
    lum = radiance @ LUMINANCE
    n_sun = table.size * round(P_SUN * 16) // 16
    # The first round(P_sun 16) / 16 of the entries are the sun, the rest none of it: a pixel's
    # 16 strata hold a fixed number of sun samples.
    assert np.all(lum[:n_sun] >= tau) and np.all(lum[n_sun:] < tau)
    # Each entry's pdf is the mixture's, so the table's mean of L / pdf is the map's power
    # (the sun's entries exactly; the sky's up to its sin(theta) within a texel, the
    # quadrature error of 4096 draws: 1 % is 10 standard errors of the sky's part).
    assert np.mean(lum / pdf) == pytest.approx(SUN_POWER + SKY * 4 * np.pi, rel=0.01)
    assert np.mean(lum[:n_sun] / pdf[:n_sun]) * n_sun / table.size == pytest.approx(SUN_POWER, rel=1e-3)
    # MIS reads the same density back along each entry's direction.
    import drjit as dr

    _, pdf_lookup = table.lookup(table.direction)
    assert np.allclose(np.asarray(pdf_lookup), pdf, rtol=1e-3)
    assert dr.width(pdf_lookup) == table.size


@pytest.fixture
def sunny_floor(floor_scene_parts):
    """conftest's real floor under the sun map, one unfiltered 16-spp frame."""
    capture, _ = floor_scene_parts
    r = Renderer(Scene(capture, sun_environment(), [], TraceSettings(aa=4, secondary=4)))
    return r, r.render(seed=3, filtered=False)


def test_sun_irradiance_of_an_unoccluded_floor_has_no_count_noise(sunny_floor):
    import drjit as dr
    import mitsuba as mi

    from mixray.tracer import SEED_SECONDARY, _rng, interleaved_strata

    r, f = sunny_floor
    h, w = f.buffers["M"].shape
    # Every pixel draws the same number of its 16 samples from the sun: round(P_sun 16).
    lanes = h * w * 16
    lane = dr.arange(mi.UInt32, lanes)
    u_env, _, _ = interleaved_strata(lane // 16, (lane % 4) * 4 + (lane // 4) % 4, 16, w, 3, _rng(lanes, 3, SEED_SECONDARY))
    _, radiance, _ = r.table.to_numpy()
    entry = np.minimum((np.asarray(u_env) * r.table.size).astype(int), r.table.size - 1)
    sun_samples = (radiance @ LUMINANCE >= r.bright_luminance)[entry].reshape(-1, 16).sum(axis=1)
    assert np.all(sun_samples == round(P_SUN * 16))
    # So E_sun has no count noise: what is left is the cosine and sin(theta) across the
    # 0.7-degree texel, +-0.6 %; a count off by one would be 1 / 5 = 20 %. (The bottom row
    # but one, 3 % of the pixels, has one shadow ray stopped by the screen-space march at
    # the image's border.)
    e_sun = f.buffers["E_sun_r"] @ LUMINANCE
    expected = SUN * np.cos(np.pi * (SUN_TEXEL[0] + 0.5) / H) * texel_solid_angle(SUN_TEXEL[0])
    assert np.mean(np.abs(e_sun / expected - 1) < 0.01) > 0.96
    # The sky's part is the rest of E_dir: pi L for an unoccluded floor, within the noise of
    # the mean over 1728 pixels (4 standard errors).
    rest = (f.buffers["E_dir_r"] - f.buffers["E_sun_r"]) @ LUMINANCE
    assert abs(rest.mean() - np.pi * SKY) < 4 * rest.std() / np.sqrt(rest.size)


def test_the_filter_leaves_the_sun_as_it_is_and_filters_the_rest(sunny_floor):
    r, f = sunny_floor
    b = dict(f.buffers)
    for whole, sun in SUN_BUFFERS.items():
        b[whole] = b[sun] + 0.37  # the sun's samples plus a constant rest
    out, _ = r.filter_buffers(b)
    for whole, sun in SUN_BUFFERS.items():
        if whole.endswith("_v"):
            continue  # no virtual surface here
        # The rest is constant, so it comes back within the shared-exponent step (2^-9 of
        # its value); the sun's part comes back unchanged.
        assert np.allclose(out[whole] - b[sun], 0.37, rtol=0, atol=0.37 * 2.0**-9 + 1e-4 * b[sun].max()), whole
