"""Objects in awkward places: off screen (its shadow still falls on screen), behind the
camera, straddling the camera plane, containing the camera, and cutting into the real
floor. Each is checked against ray-sphere geometry computed here (analytic masks; pixels
within one pixel of a mask's edge are left out, as a pixel there holds both)."""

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

from ..helpers import FLOOR_Y, SUN_MAP_SHAPE, SUN_TEXEL, pitched_pose, sphere, sun_environment

INTR = Intrinsics(40.0, 40.0, 24.0, 18.0)
W, H = 48, 36
POSE = pitched_pose(50)


def sun_direction(env) -> np.ndarray:
    """World unit direction towards the sun texel's centre."""
    v, u = (SUN_TEXEL[0] + 0.5) / SUN_MAP_SHAPE[0], (SUN_TEXEL[1] + 0.5) / SUN_MAP_SHAPE[1]
    return env.env_to_world @ np.array(latlong_to_direction(np.array(u), np.array(v)), float)


def ray_sphere(origins, directions, centre, radius) -> np.ndarray:
    """Nearest positive hit distance of each ray with the sphere (inf if none)."""
    oc = origins - centre
    b = np.sum(oc * directions, axis=-1)
    disc = b * b - (np.sum(oc * oc, axis=-1) - radius * radius)
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = -b - root, -b + root
    t = np.where(near > 1e-6, near, far)
    return np.where((disc >= 0) & (t > 1e-6), t, np.inf)


def floor_points() -> np.ndarray:
    """World points of the floor y = FLOOR_Y seen at each pixel centre (H x W x 3)."""
    d = pixel_directions(INTR, W, H) @ POSE[:3, :3].T
    t = (FLOOR_Y - POSE[1, 3]) / d[..., 1]
    return POSE[:3, 3] + t[..., None] * d


def render(objects, env):
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], INTR, W, H, cam_to_world=POSE)
    return Renderer(Scene(capture, env, objects, TraceSettings(aa=4, secondary=4))).render(seed=1, filtered=False)


def interior(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixels well inside ``mask``, pixels well outside it)."""
    return ndimage.binary_erosion(mask, iterations=1), ~ndimage.binary_dilation(mask, iterations=1)


def assert_sun_shadow(frame, shadow: np.ndarray):
    """Inside the analytic shadow no sun sample reaches the floor; outside, all that reach
    it without the object still do (E_sun_rv = E_sun_r)."""
    b = frame.buffers
    inside, outside = interior(shadow)
    assert inside.sum() >= 10 and outside.sum() >= 10
    assert np.all(b.E_sun_r[inside] > 0) and np.all(b.E_sun_rv[inside] == 0)
    assert np.array_equal(b.E_sun_rv[outside], b.E_sun_r[outside])


@pytest.mark.parametrize(
    "case, centre, rotation",
    [
        ("off screen, above the view", (0.3, -1.0, 1.5), (0.0, 0.0, 0.0)),
        ("behind the camera, lit from behind", (-0.9, -2.0, -0.5), (0.0, 180.0, 0.0)),
    ],
)
def test_an_unseen_object_still_casts_its_shadow_on_screen(case, centre, rotation):
    """Nothing of the ball is seen (M = 1 everywhere), but its shadow from the sun lies on
    the floor where the analytic shadow ray from each floor point hits it."""
    env = sun_environment()
    env = make_environment(env.radiance, rotation)
    radius = 0.3
    depth = (np.asarray(centre) - POSE[:3, 3]) @ POSE[:3, 2]  # along the view axis
    assert depth + radius < 0 if case.startswith("behind") else not np.isfinite(camera_hits(centre, radius)).any()
    frame = render([sphere(centre, radius, albedo=(0.5, 0.5, 0.5))], env)
    assert np.all(frame.buffers.M == 1)
    points = floor_points()
    hits = ray_sphere(points, np.broadcast_to(sun_direction(env), points.shape), np.asarray(centre), radius)
    shadow = np.isfinite(hits)
    assert_sun_shadow(frame, shadow)
    assert np.all(np.isfinite(frame.composite))


def camera_hits(centre, radius) -> np.ndarray:
    d = pixel_directions(INTR, W, H) @ POSE[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return ray_sphere(np.broadcast_to(POSE[:3, 3], d.shape), d, np.asarray(centre, float), radius)


def test_an_object_straddling_the_camera_plane_shows_its_front_part():
    """A ball whose centre lies in the camera's z = 0 plane: the pixels whose rays hit it
    (analytically) see it, the others the floor."""
    centre = POSE[:3, :3] @ np.array([0.25, 0.2, 0.0])  # in the camera plane, to the lower right
    seen = np.isfinite(camera_hits(centre, 0.3))
    frame = render([sphere(centre, 0.3, albedo=(0.5, 0.5, 0.5))], sun_environment())
    inside, outside = interior(seen)
    assert inside.sum() >= 20
    assert np.all(frame.buffers.M[inside] == 0) and np.all(frame.buffers.M[outside] == 1)
    assert np.all(np.isfinite(frame.composite))


def test_a_camera_inside_an_object_sees_only_its_unlit_inside():
    """Defined behaviour: every camera ray meets the object's inside, which every light
    direction is blocked from (the object is closed), so the image is the object's inside,
    black; nothing is NaN."""
    frame = render([sphere(POSE[:3, 3], 0.5, albedo=(0.5, 0.5, 0.5))], sun_environment())
    assert np.all(frame.buffers.M == 0)
    assert np.all(np.isfinite(frame.composite)) and frame.composite.max() == 0


def test_an_object_cutting_into_the_floor_shows_where_it_is_nearer():
    """A ball centred on the floor: a pixel sees it where the camera ray meets it before the
    floor (its upper half), else the floor; its lower half stays hidden."""
    centre, radius = np.array([0.0, FLOOR_Y, 1.4]), 0.3
    t_ball = camera_hits(centre, radius)
    d = pixel_directions(INTR, W, H) @ POSE[:3, :3].T
    t_floor = (FLOOR_Y - POSE[1, 3]) / d[..., 1] * np.linalg.norm(d, axis=-1)
    seen = t_ball < t_floor
    frame = render([sphere(centre, radius, albedo=(0.5, 0.5, 0.5))], sun_environment())
    inside, outside = interior(seen)
    assert inside.sum() >= 20
    assert np.all(frame.buffers.M[inside] == 0) and np.all(frame.buffers.M[outside] == 1)
    assert np.all(np.isfinite(frame.composite))
