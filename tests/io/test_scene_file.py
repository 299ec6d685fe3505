"""Scene files (io.scene_file): bad input gets a clear error naming the file and the field."""

from __future__ import annotations

import math
import os

import imageio.v3 as iio
import numpy as np
import pytest

import mixray
from mixray.io.images import write_exr

from ..helpers import FR1, SCENE_H, SCENE_W, write_scene


def expect_error(path, file_part, field_part):
    with pytest.raises(mixray.InputError) as info:
        mixray.load_scene(path)
    err = info.value
    assert file_part in (err.file or ""), str(err)
    assert field_part in (err.field or ""), str(err)
    return err


def test_valid_scene_loads(tmp_path):
    """The small scene loads: its size, depth 5000 / 5000 = 1 m, and 8-bit sRGB 128
    linearised to 0.21586 (IEC 61966-2-1: ((128 / 255 + 0.055) / 1.055)^2.4)."""
    scene = mixray.load_scene(write_scene(tmp_path))
    assert scene.capture.shape == (SCENE_H, SCENE_W)
    assert math.isclose(float(scene.capture.depth_m[0, 0]), 1.0)
    assert abs(float(scene.capture.color[0, 0, 0]) - 0.21586) < 1e-4
    assert scene.capture.exposure == 1.0


def test_auto_exposure_is_read_as_none(tmp_path):
    """exposure = "auto" leaves the exposure to the renderer's estimate (None)."""
    assert mixray.load_scene(write_scene(tmp_path, capture={"exposure": '"auto"'})).capture.exposure is None


def test_missing_file(tmp_path):
    """A missing depth image: the error names depth.png and capture.depth, "not found"."""
    path = write_scene(tmp_path)
    os.remove(tmp_path / "depth.png")
    err = expect_error(path, "depth.png", "capture.depth")
    assert "not found" in err.message


def test_color_depth_size_mismatch(tmp_path):
    """Colour and depth of different sizes: both sizes in the message."""
    path = write_scene(tmp_path)
    iio.imwrite(tmp_path / "depth.png", np.full((SCENE_H + 2, SCENE_W), 5000, np.uint16))
    err = expect_error(path, "scene.toml", "capture.depth")
    assert "16x12" in err.message and "16x14" in err.message


@pytest.mark.parametrize(
    "intr", ["[0.0, 20.0, 8.0, 6.0]", "[20.0, -1.0, 8.0, 6.0]", "[nan, 20.0, 8.0, 6.0]", "[20.0, 20.0, inf, 6.0]"]
)
def test_bad_intrinsics(tmp_path, intr):
    """Zero or negative focal lengths and non-finite values are refused."""
    expect_error(write_scene(tmp_path, capture={"intrinsics": intr}), "scene.toml", "capture.intrinsics")


def test_nan_or_inf_in_environment(tmp_path):
    """NaN / Inf texels in the map: the error names the map and says so."""
    path = write_scene(tmp_path)
    env = np.ones((8, 16, 3), np.float32)
    env[3, 5, 1] = np.nan
    env[4, 2, 0] = np.inf
    write_exr(str(tmp_path / "env.exr"), {"": env})
    assert "NaN/Inf" in expect_error(path, "env.exr", "envmap").message


def test_negative_environment(tmp_path):
    """A negative texel is refused."""
    path = write_scene(tmp_path)
    env = np.ones((8, 16, 3), np.float32)
    env[0, 0, 0] = -1
    write_exr(str(tmp_path / "env.exr"), {"": env})
    assert "negative" in expect_error(path, "env.exr", "envmap").message


def test_empty_mesh(tmp_path):
    """A mesh without triangles names the mesh file and object[0].mesh."""
    expect_error(write_scene(tmp_path, mesh_text="# nothing here\n"), "tri.obj", "object[0].mesh")


def test_unknown_material_type(tmp_path):
    """An unknown material type is named in the message."""
    err = expect_error(
        write_scene(tmp_path, extra='[object.material]\ntype = "metal"\n'), "scene.toml", "object[0].material.type"
    )
    assert "metal" in err.message


def test_unknown_toml_key(tmp_path):
    """A misspelt key is an error ("unknown key"), not silently ignored."""
    path = write_scene(tmp_path, capture={"exposur": "2.0"})
    assert "unknown key" in expect_error(path, "scene.toml", "capture.exposur").message


def test_depth_without_any_measurement(tmp_path):
    """An all-zero depth map (no measurement) is refused."""
    path = write_scene(tmp_path)
    iio.imwrite(tmp_path / "depth.png", np.zeros((SCENE_H, SCENE_W), np.uint16))
    expect_error(path, "depth.png", "capture.depth")


def test_sequence_and_capture_are_exclusive(tmp_path):
    """A scene has a [capture] or a [sequence], exactly one."""
    path = write_scene(tmp_path, extra='[sequence]\npath = "."\n')
    assert "exactly one" in expect_error(path, "scene.toml", "capture").message


def _sequence_scene(tmp_path, fields: str):
    (tmp_path / "fr1").symlink_to(FR1)
    write_exr(str(tmp_path / "env.exr"), {"": np.ones((8, 16, 3), np.float32)})
    path = tmp_path / "seq.toml"
    path.write_text(f'[sequence]\npath = "fr1"\n{fields}\n[envmap]\npath = "env.exr"\n')
    return path


@pytest.mark.parametrize(
    "fields, field, words",
    [
        ('frames = "3:1"', "sequence.frames", "selects no frame"),
        ('frames = "a:b"', "sequence.frames", "integers"),
        ('intrinsics = "freiburg9"', "sequence.intrinsics", "unknown preset"),
        ('fusion = "yes"', "sequence.fusion", "true or false"),
    ],
)
def test_bad_sequence_fields(tmp_path, fields, field, words):
    """Each bad [sequence] field is named, with what is wrong with it."""
    assert words in expect_error(_sequence_scene(tmp_path, fields), "seq.toml", field).message


def test_sequence_selects_frames_and_orients_the_map_by_up(tmp_path):
    """frames = "1:4" selects frames 1, 2, 3 and the capture is the first of them; up = [0,
    0, 2] puts the map's zenith on world +z; up with rotation is refused ("not both")."""
    path = _sequence_scene(tmp_path, 'frames = "1:4"')
    text = path.read_text().replace('path = "env.exr"', 'path = "env.exr"\nup = [0, 0, 2]\nyaw = 30')
    path.write_text(text)
    scene = mixray.load_scene(path)
    assert scene.sequence.numbers == [1, 2, 3]
    assert scene.capture.color_path == scene.sequence.frames[0].color_path
    assert np.allclose(scene.environment.env_to_world @ [0, -1, 0], [0, 0, 1])
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("yaw = 30", "rotation = [0, 0, 0]"))
    assert "not both" in expect_error(bad, "bad.toml", "envmap.up").message


@pytest.mark.parametrize("key", ["shadowed_bounce", "virtual_hit_bounce"])
def test_render_switches_read_as_booleans(tmp_path, key):
    """The tracer's on/off settings take true or false (default true) and name the field
    of any other value."""
    assert getattr(mixray.load_scene(write_scene(tmp_path)).trace, key) is True
    off = mixray.load_scene(write_scene(tmp_path, render={key: "false"}))
    assert getattr(off.trace, key) is False
    err = expect_error(write_scene(tmp_path, render={key: "1"}), "scene.toml", f"render.{key}")
    assert "true or false" in err.message
