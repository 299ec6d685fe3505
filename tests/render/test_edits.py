"""Set-up once, edits after: a Renderer changed in place (object moved, objects replaced,
new capture, new environment) renders what a Renderer built from scratch on the changed
scene renders, at the same seed (the same samples: equal to float rounding)."""

from __future__ import annotations

import shutil
from dataclasses import replace

import imageio.v3 as iio
import numpy as np
import pytest

import mixray
from mixray.render.environment import make_environment
from mixray.render.materials import Material
from mixray.render.virtual import Placement

from ..helpers import demo_file, write_scene

W, H = 48, 36


def spot_scene(tmp_path, translate="[0.0, 0.05, 0.8]", rotate="[0, 0, 180]"):
    """Spot on a plate 1 m away, 48 x 36, under a white map with a bright patch."""
    from mixray.io.images import write_exr

    shutil.copy(demo_file("spot.obj"), tmp_path / "spot.obj")
    path = write_scene(
        tmp_path,
        capture={"intrinsics": "[60.0, 60.0, 24.0, 18.0]"},
        obj={"mesh": '"spot.obj"', "translate": translate, "rotate": rotate, "scale": "0.2"},
        render={"aa": 2, "secondary": 2},
    )
    rng = np.random.default_rng(0)
    iio.imwrite(tmp_path / "rgb.png", rng.integers(90, 160, (H, W, 3), dtype=np.uint8))
    iio.imwrite(tmp_path / "depth.png", np.full((H, W), 5000, np.uint16))
    env = np.ones((16, 32, 3), np.float32)
    env[2:5, 10:14] = 40.0  # a light above and to the side: the object casts a shadow
    write_exr(str(tmp_path / "env.exr"), {"": env})
    return str(path)


def assert_same_frame(a, b):
    """Equal to float32 rounding: vertices rewritten through the object frame move by ~1e-7
    of their coordinates, which can flip a sample at a silhouette (max 1e-3 of the image's
    peak) but leaves the image as a whole unchanged (RMSE 1e-5 of the peak)."""
    scale = float(np.abs(b.composite).max())
    diff = a.composite - b.composite
    assert np.abs(diff).max() <= 1e-3 * scale and np.sqrt(np.mean(diff**2)) <= 1e-5 * scale


def test_moved_object_renders_as_if_loaded_there(tmp_path):
    """move_object rewrites the vertices in place; the frame equals a fresh load of the
    scene with the new translate / rotate, and moving back restores the first frame."""
    scene = mixray.load_scene(spot_scene(tmp_path))
    renderer = mixray.Renderer(scene)
    first = renderer.render(seed=3)
    moved = Placement((0.08, 0.02, 0.7), (0.0, 30.0, 180.0), 0.2)
    renderer.move_object(0, moved)
    after = renderer.render(seed=3)
    fresh = mixray.Renderer(mixray.load_scene(spot_scene(tmp_path, "[0.08, 0.02, 0.7]", "[0, 30, 180]")))
    expected = fresh.render(seed=3)
    assert np.abs(after.composite - first.composite).max() > 0.05  # the move is visible
    assert_same_frame(after, expected)
    renderer.move_object(0, Placement((0.0, 0.05, 0.8), (0.0, 0.0, 180.0), 0.2))
    assert_same_frame(renderer.render(seed=3), first)


def test_new_capture_and_environment_match_a_fresh_renderer(tmp_path):
    scene = mixray.load_scene(spot_scene(tmp_path))
    renderer = mixray.Renderer(scene)
    capture = replace(scene.capture, color=scene.capture.color[::-1].copy(), depth_m=scene.capture.depth_m * 1.1)
    renderer.set_capture(capture)
    assert_same_frame(renderer.render(seed=1), mixray.Renderer(replace(scene, capture=capture)).render(seed=1))
    env = scene.environment
    rotated = make_environment(env.radiance, (0.0, 90.0, 0.0))
    renderer.set_environment(rotated)
    expected = mixray.Renderer(replace(scene, capture=capture, environment=rotated)).render(seed=1)
    assert_same_frame(renderer.render(seed=1), expected)


@pytest.mark.slow
def test_new_material_builds_its_glossy_map_on_demand(tmp_path):
    scene = mixray.load_scene(spot_scene(tmp_path))
    renderer = mixray.Renderer(scene)
    assert renderer.glossy_maps == {}
    obj = scene.objects[0]
    glossy = Material(type="phong", albedo=(0.3, 0.3, 0.3), exponent=64.0, specular=(0.5, 0.5, 0.5))
    changed = replace(obj, parts=[replace(p, material=glossy) for p in obj.parts])
    timings = renderer.set_objects([changed])
    assert set(renderer.glossy_maps) == {64.0} and "glossy_map" in timings
    expected = mixray.Renderer(replace(scene, objects=[changed])).render(seed=2)
    assert_same_frame(renderer.render(seed=2), expected)
