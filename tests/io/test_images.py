"""Image files and atomic outputs (io.images, io.atomic)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from mixray.io.atomic import atomic_outputs, write_json
from mixray.io.images import linear_to_srgb, read_exr, srgb_to_linear, write_exr


def test_srgb_round_trip():
    """linear_to_srgb inverts srgb_to_linear on [0, 1] (fp32: 1e-6), both sides of the
    curve's linear toe (0.04045)."""
    x = np.linspace(0.0, 1.0, 1001, dtype=np.float32)
    assert np.allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-6)


def test_exr_round_trip_keeps_floats_and_object_ids_exactly(tmp_path):
    """write_exr / read_exr: float32 channels come back bit-exact, RGB groups as name.R/G/B,
    a bare image as R/G/B, and uint32 object ids as uint32 (an id above 2^24, which a float
    channel could not hold, survives)."""
    rng = np.random.default_rng(0)
    rgb = rng.random((5, 7, 3)).astype(np.float32)
    grey = rng.random((5, 7)).astype(np.float32)
    ids = np.arange(35, dtype=np.uint32).reshape(5, 7) + np.uint32(2**24 + 1)
    path = str(tmp_path / "x.exr")
    write_exr(path, {"colour": rgb, "M": grey, "object_id": ids})
    back = read_exr(path)
    assert set(back) == {"colour.R", "colour.G", "colour.B", "M", "object_id"}
    assert np.array_equal(np.stack([back[f"colour.{c}"] for c in "RGB"], -1), rgb)
    assert np.array_equal(back["M"], grey)
    assert back["object_id"].dtype == np.uint32 and np.array_equal(back["object_id"], ids)
    write_exr(path, {"": rgb})
    assert set(read_exr(path)) == {"R", "G", "B"}


def test_atomic_outputs_leave_nothing_on_failure(tmp_path):
    """A failure inside atomic_outputs leaves the output folder without any file (nor its
    staging folder); success moves every file in."""
    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic_outputs(str(out)) as stage:
            (open(os.path.join(stage, "a.txt"), "w")).close()
            raise RuntimeError("half-way")
    assert os.listdir(out) == []
    with atomic_outputs(str(out)) as stage:
        for name in ("a.txt", "b.txt"):
            open(os.path.join(stage, name), "w").close()
    assert sorted(os.listdir(out)) == ["a.txt", "b.txt"]


def test_write_json_replaces_the_file_whole(tmp_path):
    """write_json writes NumPy scalars as numbers and leaves no temporary file beside it."""
    path = tmp_path / "r.json"
    write_json(str(path), {"x": np.float32(1.5), "n": 3})
    import json

    assert json.loads(path.read_text()) == {"x": 1.5, "n": 3}
    assert os.listdir(tmp_path) == ["r.json"]


def test_an_atomic_file_gets_the_modes_a_plain_open_gives(tmp_path):
    """mkstemp's temporary files are private (0600); the output written through it has the
    modes of a file made by open() under the same umask (0644 under umask 022)."""
    write_json(str(tmp_path / "r.json"), {"x": 1})
    with open(tmp_path / "plain.json", "w") as fh:
        fh.write("{}")
    assert os.stat(tmp_path / "r.json").st_mode & 0o777 == os.stat(tmp_path / "plain.json").st_mode & 0o777
