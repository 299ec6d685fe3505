"""Low suns over a tilted real floor (issue: false occlusion at grazing angles): the bare
floor's sun irradiance E_sun_r is the analytic unoccluded one on every row, and a virtual
ball's long shadow is exactly the analytic one, in E_sun_rv alike, with no stair-step
bands of falsely blocked rows."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics, pixel_directions
from mixray.render.environment import latlong_to_direction, make_environment
from mixray.render.tracer import TraceSettings

from ..helpers import FLOOR_Y, pitched_pose, sphere

MAP_H, MAP_W = 128, 256
SUN_RADIANCE, SKY = 5e4, 0.05
INTR = Intrinsics(80.0, 80.0, 48.0, 36.0)
W, H = 96, 72


def low_sun(elevation_deg: float, azimuth_deg: float):
    """A map with one sun texel at the given elevation (and a dim sky): (environment, the
    texel's world direction, its (row, column), its power L dOmega)."""
    radiance = np.full((MAP_H, MAP_W, 3), SKY, np.float32)
    row = int((90 - elevation_deg) / 180 * MAP_H)
    col = int((azimuth_deg / 360 + 0.5) * MAP_W) % MAP_W
    radiance[row, col] = SUN_RADIANCE
    v, u = (row + 0.5) / MAP_H, (col + 0.5) / MAP_W
    direction = np.array(latlong_to_direction(np.array(u), np.array(v)), float)
    omega = np.sin(np.pi * v) * (2 * np.pi / MAP_W) * (np.pi / MAP_H)
    return make_environment(radiance), direction, (row, col), SUN_RADIANCE * omega


def frame(pitch_deg, env, objects=()):
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], INTR, W, H, cam_to_world=pitched_pose(pitch_deg))
    return Renderer(Scene(capture, env, list(objects), TraceSettings(aa=4, secondary=4))).render(seed=0, filtered=False)


@pytest.mark.parametrize("pitch_deg", [40, 60])
@pytest.mark.parametrize("elevation_deg", [5, 10])
def test_bare_floor_sees_the_whole_low_sun_on_every_row(pitch_deg, elevation_deg):
    """E_sun_r = L dOmega sin(elevation) for an unoccluded floor. The sun's samples spread
    over its texel, whose rows span the elevations [e0, e1]: every row's mean lies within
    [sin e0, sin e1] / sin(e) of the analytic value (+-2 % for the row's finite samples),
    and no pixel is falsely blocked (none below half of it)."""
    env, direction, (row, _), power = low_sun(elevation_deg, 0.0)
    e1, e0 = 90 - np.array([row, row + 1]) * 180 / MAP_H  # the texel's elevations
    analytic = power * -direction[1]  # the floor's normal is -y (up)
    e_sun = frame(pitch_deg, env).buffers.E_sun_r.mean(axis=2)
    lo, hi = np.sin(np.radians(e0)) / -direction[1], np.sin(np.radians(e1)) / -direction[1]
    rows = e_sun.mean(axis=1) / analytic
    assert np.all(rows >= lo * 0.98) and np.all(rows <= hi * 1.02), (rows.min(), rows.max())
    assert e_sun.min() > 0.5 * analytic


def test_a_ball_in_a_low_sun_casts_exactly_its_analytic_long_shadow():
    """A ball over the floor under a 10-degree sun ahead of the camera: no sun sample reaches
    the floor where the shadow rays towards all four corners of the sun texel hit the ball
    (the umbra), and where none does E_sun_rv = E_sun_r, so the matte of one sun is not
    darkened on rows the march falsely blocks."""
    env, _, (row, col), _ = low_sun(10.0, 0.0)
    centre, radius = np.array([0.0, FLOOR_Y - 0.15, 3.0]), 0.15
    f = frame(40, env, [sphere(centre, radius, albedo=(0.5, 0.5, 0.5))])
    d = pixel_directions(INTR, W, H) @ pitched_pose(40)[:3, :3].T
    points = (FLOOR_Y / d[..., 1])[..., None] * d  # floor point at each pixel (camera at the origin)
    hits = []
    for dv in (0, 1):
        for du in (0, 1):
            corner = np.array(latlong_to_direction(np.array((col + du) / MAP_W), np.array((row + dv) / MAP_H)), float)
            oc = points - centre
            b = oc @ corner
            disc = b * b - (np.sum(oc * oc, axis=-1) - radius**2)
            hits.append((disc >= 0) & (-b + np.sqrt(np.maximum(disc, 0)) > 0))
    umbra, touched = np.logical_and.reduce(hits), np.logical_or.reduce(hits)
    real = f.buffers.M == 1
    inside = ndimage.binary_erosion(umbra, iterations=1) & real
    outside = ~ndimage.binary_dilation(touched, iterations=1) & real
    assert inside.sum() >= 20
    assert np.all(f.buffers.E_sun_rv[inside] == 0)
    assert np.array_equal(f.buffers.E_sun_rv[outside], f.buffers.E_sun_r[outside])
