"""The probe protocol's environment map (eval.probe): traced from a point through the
real-only ground-truth scene, in mixray's own lat-long convention."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from mixray.eval.groundtruth import GroundTruthScene, _trs
from mixray.eval.probe import probe_map
from mixray.render.environment import EnvSampler, latlong_to_direction, make_environment


def smooth_map(h: int = 32, w: int = 64) -> np.ndarray:
    """A smooth, asymmetric lat-long radiance (RGB differ: a misread axis shows), continuous
    on the sphere (its variation in longitude fades to nothing at the poles)."""
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    s = np.sin(np.pi * v)
    return np.stack([1 + 0.5 * s * np.cos(2 * np.pi * u), 1 + 0.5 * v, 1.2 + 0.3 * s * np.sin(2 * np.pi * u)], -1)


def test_an_empty_scene_probe_is_the_environment_in_the_world_frame():
    """With no real geometry the probe from any point is the environment itself, turned
    into the world frame: each texel equals mixray's own lookup of the (rotated) map along
    the texel centre's direction, to the map's variation across a texel (a probe texel
    spans two map texels; mixray's lookup is the nearest texel, Mitsuba's bilinear: within
    4 %, the largest texel-to-texel change of this map being ~5 %)."""
    env = make_environment(smooth_map(), (20.0, 35.0, -10.0))
    gt = GroundTruthScene(dict)
    probe = probe_map(gt, env, (0.3, -0.2, 1.0), size=(32, 16), spp=64)
    v, u = np.meshgrid((np.arange(16) + 0.5) / 16, (np.arange(32) + 0.5) / 32, indexing="ij")
    d = np.stack(latlong_to_direction(u.ravel(), v.ravel()), -1).astype(np.float32)
    expected = EnvSampler(env).eval(mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))))
    dr.eval(expected)
    expected = np.stack([np.array(expected[c]) for c in range(3)], -1).reshape(16, 32, 3)
    # The two rows at each pole average over the most of the map's turn in longitude.
    np.testing.assert_allclose(probe[2:-2], expected[2:-2], rtol=0.04)


def test_a_wall_around_the_point_fills_its_half_of_the_probe():
    """A large dark wall 0.5 m in front of the point (+z) hides the environment in its
    directions: the probe's texels towards it (the middle of the map, phi = 0) are dark,
    those behind the point (phi = 180 degrees, the map's edges) keep the sky."""
    from mixray.eval.groundtruth import _diffuse

    wall = {
        "type": "rectangle",
        "to_world": _trs((0, 0, 0.5), (180, 0, 0), (50, 50, 1)),
        "bsdf": _diffuse((0.0, 0.0, 0.0)),
    }
    gt = GroundTruthScene(lambda: {"wall": mi.load_dict(wall)})
    env = make_environment(np.ones((16, 32, 3), np.float32))
    probe = probe_map(gt, env, (0.0, 0.0, 0.0), size=(32, 16), spp=16)
    assert probe[6:10, 14:18].max() < 1e-3  # straight ahead
    assert probe[6:10, :2].min() > 0.99  # straight behind
