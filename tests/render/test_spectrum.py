"""The environment's spectrum (render.spectrum): spherical-harmonic power, the band Be, and
the sun rule."""

from __future__ import annotations

import numpy as np

from mixray.render.environment import LUMINANCE, constant_environment, load_environment
from mixray.render.spectrum import detect_sun, environment_band, environment_power

from ..helpers import SUN_RADIANCE, SUN_SKY, demo_file, sun_environment


def test_power_of_a_dipole_map_is_analytic():
    """L = 1 + cos(theta) (theta from the zenith) is Y_00 and Y_10 only: C_0 = (sqrt(4 pi))^2
    = 4 pi, C_1 = (4 pi / 3)^2 (3 / 4 pi) = 4 pi / 3, nothing above. The texels are constant
    over their rows, which the quadrature integrates exactly enough (4 midpoints a row) that
    a 64-row map's C_0 and C_1 are within 0.1 % and the rest below 1e-4 of C_0."""
    h, w = 64, 128
    theta = np.pi * (np.arange(h) + 0.5) / h
    radiance = np.repeat((1 + np.cos(theta))[:, None, None], w, 1).repeat(3, 2).astype(np.float32)
    power = environment_power(radiance, l_max=16)
    assert abs(power[0] / (4 * np.pi) - 1) < 1e-3
    assert abs(power[1] / (4 * np.pi / 3) - 1) < 1e-3
    assert power[2:].max() < 1e-4 * power[0]


def test_environment_band_orders_soft_and_sharp_maps():
    """Be (the 1 / l^2-weighted 99 % band): a smooth map's is low (<= 2), a map with one very
    bright texel's high (> 20), a furnace has none (0)."""
    h, w = 64, 128
    theta = (np.arange(h) + 0.5) / h * np.pi
    smooth = np.repeat((1 + 0.5 * np.cos(theta))[:, None, None], w, 1).repeat(3, 2).astype(np.float32)
    sun = np.full((h, w, 3), 0.1, np.float32)
    sun[10, 40] = 5000.0
    assert environment_band(smooth) <= 2
    assert environment_band(sun) > 20
    assert environment_band(np.ones((h, w, 3), np.float32)) == 0


def test_the_sun_is_found_and_soft_maps_have_none():
    """detect_sun: the threshold of a one-texel sun lies between sky and sun (only the sun is
    at or above it); a constant map and the studio map (its bright part is soft boxes, ~0.6
    of the power over ~44 000 texels) have none; quarry_01's sun is its 7 brightest texels."""
    env = sun_environment()
    tau = detect_sun(env.radiance)
    assert tau is not None and SUN_SKY < tau <= SUN_RADIANCE
    assert detect_sun(constant_environment().radiance) is None
    assert detect_sun(load_environment(demo_file("brown_photostudio_06_1k.hdr")).radiance) is None
    quarry = load_environment(demo_file("quarry_01_1k.hdr")).radiance
    assert int((quarry @ LUMINANCE >= detect_sun(quarry)).sum()) == 7
