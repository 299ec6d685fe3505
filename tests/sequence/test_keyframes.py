"""Per-object keyframes ([[object.keyframe]], virtual.placement_at): parsing, linear
interpolation, holding outside the keys, and the errors."""

from __future__ import annotations

import pytest

import mixray
from mixray.io.scene_file import load_scene
from mixray.render.virtual import Placement, VirtualObject, placement_at

from .test_batch import plain_sequence  # noqa: F401  (the fixture)


def test_keyframes_interpolate_linearly_and_hold_outside(plain_sequence):  # noqa: F811
    """The test sequence's cube: keys at frame 1 (its own placement: the keyframe gives
    nothing) and frame 2 (translate x 0.1): frame 1.5 is half way, frames 0 and 9 hold."""
    obj = load_scene(str(plain_sequence / "scene.toml")).objects[0]
    assert [f for f, _ in obj.keyframes] == [1, 2]
    assert placement_at(obj, 0) == obj.placement == placement_at(obj, 1)
    assert placement_at(obj, 1.5).translate == pytest.approx((0.05, 0.0, 0.0))
    assert placement_at(obj, 9).translate == pytest.approx((0.1, 0.0, 0.0))


def test_rotation_and_scale_interpolate_per_component():
    """Euler angles and a scalar scale against a three-component one, a quarter of the way."""
    obj = VirtualObject(
        [], keyframes=((0, Placement((0, 0, 0), (0, 0, 0), 1.0)), (4, Placement((4, 0, 0), (0, 90, 0), (1, 2, 3))))
    )
    p = placement_at(obj, 1)
    assert p.translate == pytest.approx((1, 0, 0)) and p.rotate == pytest.approx((0, 22.5, 0))
    assert p.scale == pytest.approx((1.0, 1.25, 1.5))


@pytest.mark.parametrize(
    "keys, field",
    [
        ("[[object.keyframe]]\ntranslate = [0, 0, 0]\n", "object[0].keyframe[0].frame"),
        ("[[object.keyframe]]\nframe = 1.5\n", "object[0].keyframe[0].frame"),
        ("[[object.keyframe]]\nframe = 2\n[[object.keyframe]]\nframe = 2\n", "object[0].keyframe[1].frame"),
        ("[[object.keyframe]]\nframe = 0\nspin = 3\n", "object[0].keyframe[0].spin"),
        ("[[object.keyframe]]\nframe = 0\nscale = -1\n", "object[0].keyframe[0].scale"),
    ],
)
def test_bad_keyframes_name_the_field(plain_sequence, tmp_path, keys, field):  # noqa: F811
    """A keyframe without a frame, a fractional or repeated frame, an unknown key or a
    negative scale: an InputError naming the keyframe's field."""
    text = (plain_sequence / "scene.toml").read_text()
    head, tail = text.split("[[object.keyframe]]", 1)
    scene = tmp_path / "scene.toml"
    body = head.replace('path = "."', f'path = "{plain_sequence}"')
    body = body.replace('"cube.obj"', f'"{plain_sequence / "cube.obj"}"').replace(
        '"env.exr"', f'"{plain_sequence / "env.exr"}"'
    )
    scene.write_text(body + keys + "[render]\naa = 2\n")
    with pytest.raises(mixray.InputError) as err:
        load_scene(str(scene))
    assert err.value.field == field, str(err.value)
