"""Declared sizes are refused from the header, before decoding; 8-bit panoramas as
environment maps (linearised, with a warning)."""

from __future__ import annotations

import imageio.v3 as iio
import mitsuba as mi
import numpy as np
import pytest

from mixray.errors import InputError
from mixray.io.images import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE, linear_to_srgb, read_image
from mixray.io.ply import check_ply
from mixray.render.environment import LDRPanoramaWarning, load_environment

from .files import TETRA_F, TETRA_V, base_files, ply
from .mutations import RESIZERS, ply_recounted


def _no_decoding(monkeypatch):
    """Make every pixel decoder fail: a refusal must come from the header alone."""

    def refuse(*args, **kwargs):
        raise AssertionError("decoded the pixels of an oversized image")

    monkeypatch.setattr(iio, "imread", refuse)
    monkeypatch.setattr(mi, "Bitmap", refuse)


@pytest.mark.parametrize("name", ["rgb.png", "env.hdr", "env.exr"])
@pytest.mark.parametrize(
    "size", [(MAX_IMAGE_SIDE + 1, 1), (1, MAX_IMAGE_SIDE + 1), (MAX_IMAGE_SIDE, MAX_IMAGE_PIXELS // MAX_IMAGE_SIDE + 1)]
)
def test_oversized_image_header_is_refused_before_decoding(tmp_path, monkeypatch, name, size):
    """A header one pixel past a side bound, or past the pixel bound at a legal side, is an
    InputError naming the file and field, and no decoder runs."""
    path = tmp_path / name
    path.write_bytes(RESIZERS[path.suffix](base_files()[name], *size))
    _no_decoding(monkeypatch)
    with pytest.raises(InputError, match="declared size") as err:
        read_image(str(path), "envmap.path")
    assert err.value.file == str(path) and err.value.field == "envmap.path"


def test_image_at_the_bounds_is_not_refused_by_its_header(tmp_path):
    """The bounds are inclusive: a header declaring MAX_IMAGE_SIDE x (MAX_IMAGE_PIXELS /
    MAX_IMAGE_SIDE) passes the size check and fails only at decoding (its data is 16 x 12)."""
    path = tmp_path / "rgb.png"
    path.write_bytes(RESIZERS[".png"](base_files()["rgb.png"], MAX_IMAGE_SIDE, MAX_IMAGE_PIXELS // MAX_IMAGE_SIDE))
    with pytest.raises(InputError, match="cannot read image"):
        read_image(str(path), "capture.color")


@pytest.mark.parametrize("element,count", [("vertex", 14), ("face", 2**31)])
def test_ply_counts_past_the_file_size_are_refused(tmp_path, element, count):
    """An ascii PLY needs >= 2 bytes per property per item: 14 vertices of 3 floats need 84
    bytes alone, more than the tetrahedron's 80-byte body."""
    path = tmp_path / "m.ply"
    path.write_bytes(ply_recounted(ply(TETRA_V, TETRA_F), element, count))
    with pytest.raises(InputError, match=f"element '{element}'.*declares {count} items"):
        check_ply(str(path), "object[0].mesh")


def test_ply_face_past_the_vertices_is_refused(tmp_path):
    """Mitsuba would read vertex 7 of 4 out of bounds (heap corruption)."""
    path = tmp_path / "m.ply"
    path.write_bytes(ply(TETRA_V, [(0, 1, 7)]))
    with pytest.raises(InputError, match="indexes vertex 7, outside the 4 vertices"):
        check_ply(str(path), "object[0].mesh")
    path.write_bytes(ply(TETRA_V, TETRA_F))
    check_ply(str(path), "object[0].mesh")  # the valid file passes


def test_8bit_panorama_round_trips_its_hdr_source_within_the_quantisation_step(tmp_path):
    """An sRGB 8-bit PNG of an HDR map in [0, 1] reads back linear within half a code step
    times the decoding curve's largest slope (2.4 / 1.055, at white); a texel above 1 comes
    back clipped to 1; and the load warns that LDR clips the light."""
    rng = np.random.default_rng(7)
    radiance = rng.uniform(0.0, 1.0, (16, 32, 3)).astype(np.float32)
    radiance[3, 5] = 20.0  # a sun the PNG cannot hold
    path = tmp_path / "pano.png"
    iio.imwrite(path, (linear_to_srgb(radiance) * 255 + 0.5).astype(np.uint8))
    with pytest.warns(LDRPanoramaWarning, match="clips the light"):
        env = load_environment(str(path))
    error = np.abs(env.radiance - np.minimum(radiance, 1.0))
    step = 0.5 / 255 * 2.4 / 1.055
    assert error.max() <= step + 1e-6
    assert error.max() > step / 10  # it is quantised (the bound is not vacuous)
    assert np.allclose(env.radiance[3, 5], 1.0)


def test_hdr_map_loads_without_the_ldr_warning(tmp_path):
    import warnings

    path = tmp_path / "env.hdr"
    path.write_bytes(base_files()["env.hdr"])
    with warnings.catch_warnings():
        warnings.simplefilter("error", LDRPanoramaWarning)
        env = load_environment(str(path))
    assert env.radiance.max() == pytest.approx(20.0, rel=1e-2)  # RGBE keeps 8-bit mantissas
