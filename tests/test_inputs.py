"""Bad input: each gets a clear error naming the file and the field, and no output."""

from __future__ import annotations

import math
import os

import imageio.v3 as iio
import numpy as np
import pytest
from typer.testing import CliRunner

import mixray
from mixray.cli import app
from mixray.outputs import write_exr

W, H = 16, 12


def write_scene(folder, capture=None, envmap=None, obj=None, render=None, extra="", mesh_text=None):
    """A small valid scene in ``folder``; keyword tables override/extend its fields."""
    iio.imwrite(folder / "rgb.png", np.full((H, W, 3), 128, np.uint8))
    iio.imwrite(folder / "depth.png", np.full((H, W), 5000, np.uint16))
    env = np.ones((8, 16, 3), np.float32)
    write_exr(str(folder / "env.exr"), {"": env})
    (folder / "tri.obj").write_text(mesh_text if mesh_text is not None else "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n")

    def table(name, fields):
        lines = [f"[{name}]"] + [f"{k} = {v}" for k, v in fields.items()]
        return "\n".join(lines) + "\n"

    cap = {"color": '"rgb.png"', "depth": '"depth.png"', "depth_scale": "5000.0",
           "intrinsics": "[20.0, 20.0, 8.0, 6.0]", "exposure": "1.0", **(capture or {})}
    env_t = {"path": '"env.exr"', **(envmap or {})}
    obj_t = {"mesh": '"tri.obj"', "translate": "[0, 0, 0.5]", **(obj or {})}
    text = table("capture", cap) + table("envmap", env_t) + table("[object]", obj_t)
    text += table("render", {"aa": 1, "secondary": 1, **(render or {})}) + extra
    path = folder / "scene.toml"
    path.write_text(text)
    return path


def expect_error(path, file_part, field_part):
    with pytest.raises(mixray.InputError) as info:
        mixray.load_scene(path)
    err = info.value
    assert file_part in (err.file or ""), str(err)
    assert field_part in (err.field or ""), str(err)
    return err


def test_valid_scene_loads(tmp_path):
    scene = mixray.load_scene(write_scene(tmp_path))
    assert scene.capture.shape == (H, W)
    assert math.isclose(float(scene.capture.depth_m[0, 0]), 1.0)
    # 8-bit sRGB 128 linearises to 0.2158
    assert abs(float(scene.capture.color[0, 0, 0]) - 0.21586) < 1e-4


def test_missing_file(tmp_path):
    path = write_scene(tmp_path)
    os.remove(tmp_path / "depth.png")
    err = expect_error(path, "depth.png", "capture.depth")
    assert "not found" in err.message


def test_color_depth_size_mismatch(tmp_path):
    path = write_scene(tmp_path)
    iio.imwrite(tmp_path / "depth.png", np.full((H + 2, W), 5000, np.uint16))
    err = expect_error(path, "scene.toml", "capture.depth")
    assert "16x12" in err.message and "16x14" in err.message


@pytest.mark.parametrize("intr", ["[0.0, 20.0, 8.0, 6.0]", "[20.0, -1.0, 8.0, 6.0]", "[nan, 20.0, 8.0, 6.0]", "[20.0, 20.0, inf, 6.0]"])
def test_bad_intrinsics(tmp_path, intr):
    expect_error(write_scene(tmp_path, capture={"intrinsics": intr}), "scene.toml", "capture.intrinsics")


def test_nan_or_inf_in_environment(tmp_path):
    path = write_scene(tmp_path)
    env = np.ones((8, 16, 3), np.float32)
    env[3, 5, 1] = np.nan
    env[4, 2, 0] = np.inf
    write_exr(str(tmp_path / "env.exr"), {"": env})
    err = expect_error(path, "env.exr", "envmap")
    assert "NaN/Inf" in err.message


def test_negative_environment(tmp_path):
    path = write_scene(tmp_path)
    env = np.ones((8, 16, 3), np.float32)
    env[0, 0, 0] = -1
    write_exr(str(tmp_path / "env.exr"), {"": env})
    assert "negative" in expect_error(path, "env.exr", "envmap").message


def test_empty_mesh(tmp_path):
    path = write_scene(tmp_path, mesh_text="# nothing here\n")
    expect_error(path, "tri.obj", "object[0].mesh")


def test_unknown_material_type(tmp_path):
    path = write_scene(tmp_path, extra='[object.material]\ntype = "metal"\n')
    err = expect_error(path, "scene.toml", "object[0].material.type")
    assert "metal" in err.message


def test_unknown_toml_key(tmp_path):
    path = write_scene(tmp_path, capture={"exposur": "2.0"})
    assert "unknown key" in expect_error(path, "scene.toml", "capture.exposur").message


def test_depth_without_any_measurement(tmp_path):
    path = write_scene(tmp_path)
    iio.imwrite(tmp_path / "depth.png", np.zeros((H, W), np.uint16))
    expect_error(path, "depth.png", "capture.depth")


def test_bad_input_leaves_no_output(tmp_path):
    path = write_scene(tmp_path, capture={"intrinsics": "[0.0, 20.0, 8.0, 6.0]"})
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["render", str(path), "--out", str(out)])
    assert result.exit_code == 2
    assert "capture.intrinsics" in result.output
    assert not out.exists() or not any(out.iterdir())


def test_render_writes_every_output(tmp_path):
    path = write_scene(tmp_path)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["render", str(path), "--out", str(out), "--seed", "3"])
    assert result.exit_code == 0, result.output
    from mixray.outputs import read_exr

    names = sorted(p.name for p in out.iterdir())
    assert names == ["buffers.exr", "composite.exr", "composite.png", "filter.exr", "filter_sigma.png", "layers.exr", "report.json"]
    aovs = read_exr(str(out / "filter.exr"))
    assert {"band_E_dir_rv", "sigma_px_E_dir_rv", "sigma_px_L_glossy"} <= set(aovs)
    import json

    report = json.loads((out / "report.json").read_text())
    assert report["seed"] == 3 and {"trace", "filter", "composite"} <= set(report["timings_s"])
    layers = read_exr(str(out / "layers.exr"))
    buffers = read_exr(str(out / "buffers.exr"))
    comp = read_exr(str(out / "composite.exr"))
    # The layers rebuild the composite: plate * matte * (1 - alpha) + premultiplied virtual.
    plate = mixray.load_scene(path).capture.color
    m = 1 - layers["virtual.A"][..., None]
    rebuilt = plate * np.stack([layers[f"matte.{c}"] for c in "RGB"], -1) * m + np.stack([layers[f"virtual.{c}"] for c in "RGB"], -1)
    assert np.allclose(rebuilt, np.stack([comp[c] for c in "RGB"], -1), rtol=1e-5, atol=1e-6)
    # Alpha: the pooled coverage, or the primary samples' M where the filter could not fill
    # a kind the pooled one needs.
    alpha_is = np.isclose(layers["virtual.A"], 1 - buffers["coverage"]) | np.isclose(layers["virtual.A"], 1 - buffers["M"])
    assert alpha_is.all()


@pytest.mark.parametrize("command", ["render", "render-seq", "eval", "demo", "bench", "flatland", "eval-filter"])
def test_every_command_has_help_with_example(command):
    result = CliRunner().invoke(app, [command, "--help"])
    assert result.exit_code == 0
    assert "Example: mixray" in result.output


def test_sequence_and_capture_are_exclusive(tmp_path):
    path = write_scene(tmp_path, extra='[sequence]\npath = "."\n')
    assert "exactly one" in expect_error(path, "scene.toml", "capture").message


def _sequence_scene(tmp_path, fields: str):
    (tmp_path / "fr1").symlink_to(os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "examples", "tum_fr1_360")))
    write_exr(str(tmp_path / "env.exr"), {"": np.ones((8, 16, 3), np.float32)})
    path = tmp_path / "seq.toml"
    path.write_text(f'[sequence]\npath = "fr1"\n{fields}\n[envmap]\npath = "env.exr"\n')
    return path


@pytest.mark.parametrize("fields, field, words", [
    ('frames = "3:1"', "sequence.frames", "selects no frame"),
    ('frames = "a:b"', "sequence.frames", "integers"),
    ('intrinsics = "freiburg9"', "sequence.intrinsics", "unknown preset"),
    ('fusion = "yes"', "sequence.fusion", "true or false"),
])
def test_bad_sequence_fields(tmp_path, fields, field, words):
    assert words in expect_error(_sequence_scene(tmp_path, fields), "seq.toml", field).message


def test_sequence_selects_frames_and_orients_the_map_by_up(tmp_path):
    path = _sequence_scene(tmp_path, 'frames = "1:4"')
    text = path.read_text().replace('path = "env.exr"', 'path = "env.exr"\nup = [0, 0, 2]\nyaw = 30')
    path.write_text(text)
    scene = mixray.load_scene(path)
    assert scene.sequence.numbers == [1, 2, 3]
    assert scene.capture.color_path == scene.sequence.frames[0].color_path
    assert np.allclose(scene.environment.env_to_world @ [0, -1, 0], [0, 0, 1])  # zenith on up
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("yaw = 30", "rotation = [0, 0, 0]"))
    assert "not both" in expect_error(bad, "bad.toml", "envmap.up").message
