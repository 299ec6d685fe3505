"""Capture layouts (sequence.layouts, record3d, open3d_layout, scannet): one synthetic scene
written in each layout's conventions lands on the same pixels as through the TUM path, with
its intrinsics and poses round-tripped; bad Record3D metadata is named."""

from __future__ import annotations

import json
import zipfile
from dataclasses import astuple

import numpy as np
import pytest
from scipy import ndimage

import mixray
from mixray.render.resample import scale_intrinsics
from mixray.sequence.layouts import detect_layout

from . import layout_fixtures as fx


def _load(tmp_path, sub, extra="", render=""):
    return mixray.load_scene(fx.write_scene_file(tmp_path, sub, extra, render))


def _assert_same_pixels(mask, reference):
    """Pixels that differ lie on the reference's outline (within 1 pixel: the edge falls
    inside an edge pixel in one path and beside it in the other), and IoU >= 0.98 (the
    outline is ~1.2 % of the box's ~68000 pixels)."""
    square = np.ones((3, 3), bool)  # "within 1 pixel" includes diagonal neighbours (slanted edges)
    band = ndimage.binary_dilation(reference, square) & ~ndimage.binary_erosion(reference, square)
    assert not np.any((mask ^ reference) & ~band)
    assert (mask & reference).sum() / (mask | reference).sum() >= 0.98


@pytest.fixture
def reference(tmp_path):
    """The scene through the TUM path at the target size: its foreground mask."""
    fx.write_tum(tmp_path / "tum", fx.TARGET_INTR, fx.TARGET, fx.camera_pose())
    capture = _load(tmp_path, "tum").capture
    assert capture.shape == fx.TARGET[::-1]
    return fx.foreground(capture.depth_m)


def test_record3d_lands_on_the_tum_pixels(tmp_path, reference):
    """1920 x 1440 colour and 256 x 192 depth fit to 640 x 480 (max_pixels' default): K
    (stored column-major, colour-sized) scaled by 1/3 gives back the target intrinsics
    exactly; the ARKit pose becomes the OpenCV camera in ARKit's y-up world; the upsampled
    depth puts the box on the TUM path's pixels; low-confidence depth is dropped."""
    low = (slice(10, 30), slice(200, 230))  # depth pixels marked low confidence, on the wall
    fx.write_record3d(tmp_path / "scan.r3d", fx.camera_pose(), low_confidence=low)
    assert detect_layout(str(tmp_path / "scan.r3d")) == "record3d"
    capture = _load(tmp_path, "scan.r3d").capture
    assert capture.shape == (480, 640)
    assert np.allclose(astuple(capture.intrinsics), astuple(fx.TARGET_INTR), rtol=0, atol=1e-9)
    assert np.allclose(capture.cam_to_world, fx.ARKIT_WORLD @ fx.camera_pose(), atol=1e-9)
    _assert_same_pixels(fx.foreground(capture.depth_m), reference)
    # The low-confidence patch (2.5 output pixels per depth pixel) is empty inside, beyond
    # the window's reach (2 depth pixels) from its valid neighbours.
    assert np.all(capture.depth_m[25 + 5 : 75 - 5, 500 + 5 : 575 - 5] == 0)
    assert np.all(capture.depth_m[:20, :400] > 0)


def test_open3d_lands_on_the_tum_pixels(tmp_path, reference):
    """Open3D's own writers (PinholeCameraIntrinsic JSON, trajectory.log): intrinsics and the
    camera-to-world pose read back as written, and the box on the TUM path's pixels."""
    fx.write_open3d(tmp_path / "o3d", fx.camera_pose())
    assert detect_layout(str(tmp_path / "o3d")) == "open3d"
    capture = _load(tmp_path, "o3d").capture
    assert np.allclose(astuple(capture.intrinsics), astuple(fx.TARGET_INTR), rtol=0, atol=1e-9)
    assert np.allclose(capture.cam_to_world, fx.camera_pose(), atol=1e-6)  # trajectory.log's printed digits
    _assert_same_pixels(fx.foreground(capture.depth_m), reference)


def test_scannet_registers_depth_into_the_colour_camera(tmp_path):
    """A 640 x 480 depth camera 2.5 cm beside and 1 degree off the 1296 x 968 colour camera:
    colour fits to 641 x 479 (max_pixels), intrinsics scaled as c' = (c + 0.5) s - 0.5, and
    the registered depth holds the box on the TUM path's pixels at the colour camera's
    z-depth (median within 1 mm: the PNG's millimetres)."""
    fx.write_scannet(tmp_path / "scannet", fx.camera_pose())
    assert detect_layout(str(tmp_path / "scannet")) == "scannet"
    capture = _load(tmp_path, "scannet").capture
    assert capture.shape == (479, 641)
    expected = scale_intrinsics(fx.SCANNET_COLOR, 641 / 1296, 479 / 968)
    assert np.allclose(astuple(capture.intrinsics), astuple(expected), rtol=0, atol=1e-9)
    assert np.allclose(capture.cam_to_world, fx.camera_pose(), atol=1e-8)
    fx.write_tum(tmp_path / "tum", expected, (641, 479), fx.camera_pose())
    ref = _load(tmp_path, "tum").capture.depth_m
    _assert_same_pixels(fx.foreground(capture.depth_m), fx.foreground(ref))
    inner = ndimage.binary_erosion(fx.foreground(ref), iterations=2) & (capture.depth_m > 0)
    assert np.median(np.abs(capture.depth_m - ref)[inner]) < 1e-3


def _bad_r3d(tmp_path, change):
    path = tmp_path / "bad.r3d"
    fx.write_record3d(path, fx.camera_pose(), size=(64, 48), depth_size=(16, 12))
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    meta = json.loads(members["metadata"])
    change(meta, members)
    members["metadata"] = json.dumps(meta).encode()
    with zipfile.ZipFile(path, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    return path


@pytest.mark.parametrize(
    "change, field, words",
    [
        (lambda m, z: m.update(K=m["K"][:8]), "metadata.K", "9 numbers"),
        (lambda m, z: m.update(w=100000), "metadata.w", "[1, 8192]"),
        (lambda m, z: m.update(dh="12"), "metadata.dh", "integer"),
        (lambda m, z: m["poses"][0].__setitem__(0, float("nan")), "metadata.poses[0]", "finite"),
        (lambda m, z: m["poses"][0].__setitem__(slice(0, 4), [0, 0, 0, 0]), "metadata.poses[0]", "quaternion"),
        (lambda m, z: m.update(fps=-1), "metadata.fps", "positive"),
        (lambda m, z: z.pop("rgbd/0.depth"), "rgbd/0.depth", "missing"),
        (lambda m, z: z.update({"rgbd/0.depth": __import__("lzfse").compress(b"\0" * 100)}), "rgbd/0.depth", "768"),
        (lambda m, z: z.update({"rgbd/0.depth": b"not lzfse"}), "rgbd/0.depth", "LZFSE"),
        (lambda m, z: z.update({"rgbd/0.jpg": b"not a jpeg"}), "rgbd/0.jpg", "decode"),
    ],
)
def test_bad_record3d_input_names_the_member_and_field(tmp_path, change, field, words):
    """Every bad metadata field or member is an InputError naming the .r3d file and the field
    (declared sizes are bounded before anything is allocated)."""
    path = _bad_r3d(tmp_path, change)
    with pytest.raises(mixray.InputError) as err:
        _load(tmp_path, "bad.r3d")
    assert err.value.file == str(path) and err.value.field == field and words in err.value.message


def test_a_layout_can_be_forced_and_its_foreign_keys_are_refused(tmp_path):
    """layout = "folder" reads a TUM folder's images as a plain folder would (it has no
    color/: the error says so); Record3D carries its own intrinsics (a given one is refused)."""
    fx.write_tum(tmp_path / "tum", fx.TARGET_INTR, fx.TARGET, fx.camera_pose())
    with pytest.raises(mixray.InputError, match="color"):
        _load(tmp_path, "tum", 'layout = "folder"')
    with pytest.raises(mixray.InputError) as err:
        _load(tmp_path, "tum", 'layout = "kinect"')
    assert err.value.field == "sequence.layout"
    fx.write_record3d(tmp_path / "scan.r3d", fx.camera_pose(), size=(64, 48), depth_size=(16, 12))
    with pytest.raises(mixray.InputError) as err:
        _load(tmp_path, "scan.r3d", 'intrinsics = "freiburg1"')
    assert err.value.field == "sequence.intrinsics"


@pytest.mark.parametrize(
    "layout, write",
    [
        ("scan.r3d", lambda p: fx.write_record3d(p, fx.camera_pose())),
        ("o3d", lambda p: fx.write_open3d(p, fx.camera_pose())),
        ("scannet", lambda p: fx.write_scannet(p, fx.camera_pose())),
    ],
)
def test_each_layout_renders_at_max_pixels(tmp_path, layout, write):
    """Each layout's scene through load_scene and the Renderer at max_pixels = 48 x 36: the
    frame fits that size and, with no virtual object, the composite is the plate (matte 1)
    to 1e-5."""
    write(tmp_path / layout)
    scene = _load(tmp_path, layout, render=f"max_pixels = {48 * 36}\naa = 1\nsecondary = 1")
    frame = mixray.Renderer(scene).render(seed=0)
    h, w = frame.composite.shape[:2]
    assert h * w <= 48 * 36 and min(h, w) >= 35
    assert np.allclose(frame.composite, scene.capture.color, rtol=1e-5, atol=1e-6)
