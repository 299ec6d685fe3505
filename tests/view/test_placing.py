"""Placing on the real surface: drop to surface and up-axis alignment, against geometry
worked out by hand (a cube on a floor, axes turned onto normals)."""

from __future__ import annotations

import numpy as np

from mixray.render.environment import euler_xyz_matrix
from mixray.render.virtual import Placement
from mixray.view.placing import aligned_rotate, drop_on_surface

CUBE = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])


def test_a_cube_dropped_on_a_floor_stands_on_it_above_the_cursor():
    """A 0.2 m cube onto the floor y = 1 (world y down, the floor's normal -y) at (0.3, 1, 2):
    its centre goes to (0.3, 0.9, 2), its bottom face on y = 1."""
    translate = drop_on_surface(CUBE, Placement(scale=0.2), np.array([0.3, 1.0, 2.0]), np.array([0.0, -1.0, 0.0]))
    np.testing.assert_allclose(translate, [0.3, 0.9, 2.0], atol=1e-12)


def test_a_turned_object_touches_a_slanted_surface_with_its_lowest_vertex():
    rng = np.random.default_rng(4)
    placement = Placement(rotate=tuple(rng.uniform(-180, 180, 3)), scale=0.3)
    point, normal = np.array([0.1, 0.4, 1.5]), np.array([0.2, -1.0, -0.3]) / np.linalg.norm([0.2, -1.0, -0.3])
    t = np.array(drop_on_surface(CUBE, placement, point, normal))
    world = CUBE @ placement.matrix()[:3, :3].T + t
    heights = (world - point) @ normal
    assert abs(heights.min()) < 1e-12 and heights.max() > 0.1  # touching, not sunk in
    centre = 0.5 * (world.min(axis=0) + world.max(axis=0)) - point
    np.testing.assert_allclose(centre - (centre @ normal) * normal, 0.0, atol=1e-12)  # above the point


def test_aligned_rotate_turns_the_up_axis_onto_the_normal():
    rng = np.random.default_rng(5)
    for _ in range(20):
        rotate = tuple(rng.uniform(-180, 180, 3))
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        turned = euler_xyz_matrix(aligned_rotate(Placement(rotate=rotate), n))
        np.testing.assert_allclose(turned @ [0.0, 1.0, 0.0], n, atol=1e-9)
    same = aligned_rotate(Placement(rotate=(10.0, 20.0, 30.0)), euler_xyz_matrix((10.0, 20.0, 30.0))[:, 1])
    np.testing.assert_allclose(same, [10.0, 20.0, 30.0], atol=1e-9)  # already aligned: unchanged
