"""Lens distortion (render.lens) and capture resampling (render.resample): a checkerboard
rendered through the distortion model comes back to its pinhole corners; max_pixels' size
and intrinsics rule; depth never mixed; joint bilateral upsampling keeps a step at the
colour edge; the TUM presets' distortion through a scene file."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import mixray
from mixray.io.images import write_exr
from mixray.render.camera import Intrinsics
from mixray.render.capture import Capture
from mixray.render.lens import NO_DISTORTION, displacement_px, undistort, undistortion_map
from mixray.render.resample import fit_capture, fitted_size, joint_bilateral_upsample, resize_depth, scale_intrinsics
from mixray.sequence.loaders import TUM_DISTORTION

from ..helpers import FR1, SCENE_H, SCENE_W, write_scene

INTR = Intrinsics(258.65, 258.23, 159.32, 127.66)  # freiburg1 at 320 x 240
W, H = 320, 240
SQUARE = 0.1  # metres; the board lies in the plane z = 1 m, 8 x 6 squares about the axis


def _board(xn, yn):
    """Checkerboard value (0.1 / 0.9; white beyond its 8 x 6 squares) at normalised pinhole
    coordinates (plane z = 1)."""
    inside = (np.abs(xn) < 4 * SQUARE) & (np.abs(yn) < 3 * SQUARE)
    black = (np.floor(xn / SQUARE) + np.floor(yn / SQUARE)) % 2 > 0
    return np.where(inside & black, 0.1, 0.9)


def _distorted_board(coeffs, supersample=4):
    """The board as the distorted lens images it: each sub-pixel's undistorted ray (OpenCV's
    iterative inverse of the model) looks up the board; supersampled for anti-aliasing."""
    k = np.array([[INTR.fx, 0, INTR.cx], [0, INTR.fy, INTR.cy], [0, 0, 1]])
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    u, v = np.meshgrid(np.arange(W)[:, None] + offsets, np.arange(H)[:, None] + offsets)
    pts = np.stack([u.ravel(), v.ravel()], -1)[:, None, :].astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    n = cv2.undistortPoints(pts, k, np.asarray(coeffs), None, np.eye(3), np.eye(3), crit)[:, 0]
    img = _board(n[:, 0], n[:, 1]).reshape(H, supersample, W, supersample).mean(axis=(1, 3))
    return img.astype(np.float32)


def test_undistorted_checkerboard_corners_sit_at_their_pinhole_projection():
    """The freiburg1 lens moves the board's inner corners by up to 2.5 px at 320 x 240; after
    undistortion OpenCV's sub-pixel corner finder puts every corner within 0.35 px of its
    pinhole projection, the mean within 0.05 px of the finder's own error on the same board
    seen through a pinhole lens (0.09 px mean, 0.22 max: its bias on a box-filtered board);
    measured 0.12 mean, 0.29 max."""
    coeffs = TUM_DISTORTION["freiburg1"]
    board = _distorted_board(coeffs)
    capture = Capture(np.repeat(board[..., None], 3, 2), np.ones((H, W), np.float32), INTR)
    gx, gy = np.meshgrid(np.arange(-3, 4) * SQUARE, np.arange(-2, 3) * SQUARE)
    truth = np.stack([INTR.fx * gx + INTR.cx, INTR.fy * gy + INTR.cy], -1).reshape(-1, 2)

    def corners(img):
        found, c = cv2.findChessboardCorners((img * 255).astype(np.uint8), (7, 5))
        assert found
        c = cv2.cornerSubPix(
            img.astype(np.float32), c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        ).reshape(-1, 2)
        return np.linalg.norm(c[:, None] - truth[None], axis=-1).min(1)  # each corner's distance to its truth

    err = corners(undistort(capture, coeffs).color[..., 0])
    own = corners(_distorted_board(NO_DISTORTION))  # the finder's own error, through a pinhole lens
    assert err.max() < 0.35 and err.mean() < own.mean() + 0.05
    assert corners(board).max() > 2.0


def test_depth_undistortion_only_moves_depths():
    """Depth goes through the same map by nearest pixel: every output depth is an input depth
    or 0, none interpolated; 0 only where the map leaves the image (fr2 at the corners)."""
    rng = np.random.default_rng(0)
    depth = rng.choice([0.8, 1.5, 3.0], size=(H, W)).astype(np.float32)
    out = undistort(Capture(np.zeros((H, W, 3), np.float32), depth, INTR), TUM_DISTORTION["freiburg2"]).depth_m
    assert set(np.unique(out).tolist()) <= set(np.float32([0.0, 0.8, 1.5, 3.0]).tolist())
    mx, my = undistortion_map(INTR, W, H, TUM_DISTORTION["freiburg2"])
    assert np.all(out[(mx >= 0) & (mx <= W - 1) & (my >= 0) & (my <= H - 1)] > 0)


def test_fit_size_and_intrinsics():
    """1920 x 1440 fits 640 x 480 exactly (s = 1/3); 640 x 480 is unchanged (the same
    object); a 3D point projects onto the scaled pixel position ((x + 0.5) s - 0.5)."""
    assert fitted_size(1920, 1440, 640 * 480) == (640, 480)
    assert fitted_size(1296, 968, 640 * 480) == (641, 479)
    assert fitted_size(640, 480, 640 * 480) == (640, 480)
    c = Capture(np.zeros((480, 640, 3), np.float32), np.ones((480, 640), np.float32), INTR)
    assert fit_capture(c, 640 * 480) is c
    intr = Intrinsics(1500.0, 1490.0, 955.0, 721.0)
    p = np.array([0.3, -0.2, 2.0])
    u, v = intr.project(*p)
    s = scale_intrinsics(intr, 1 / 3, 1 / 3)
    assert np.allclose(s.project(*p), ((u + 0.5) / 3 - 0.5, (v + 0.5) / 3 - 0.5), atol=1e-9)


def test_depth_resize_takes_samples_and_colour_averages():
    """Downsampling by 3: depth takes each block's centre pixel (values unchanged, no mix of
    the step's two sides); colour is the block mean."""
    depth = np.where(np.arange(9)[None, :] < 4, 1.0, 2.0).repeat(6, 0).astype(np.float32)
    color = np.arange(54 * 3, dtype=np.float32).reshape(6, 9, 3)
    small = fit_capture(Capture(color, depth, INTR), 6)
    assert small.shape == (2, 3)
    assert np.array_equal(small.depth_m, depth[1::3, 1::3])
    assert np.allclose(small.color, color.reshape(2, 3, 3, 3, 3).mean(axis=(1, 3)))
    assert np.array_equal(resize_depth(depth, 9, 6), depth)


def test_joint_bilateral_upsampling_keeps_the_step_at_the_colour_edge():
    """A depth step 1 m / 2 m sampled at 1/4 of the colour's resolution, the colour edge at
    column 37 (between depth samples): every upsampled depth is one of the two (within 1 mm:
    the other side's weight is exp(-0.5^2 / (2 0.1^2)) ~ 4e-6 of this side's) and the step
    falls exactly at the colour edge."""
    width, height, edge = 80, 40, 37
    guide = np.where(np.arange(width)[None, :, None] < edge, 0.05, 0.6) * np.ones((height, width, 3))
    x_lo = (np.arange(20) + 0.5) * 4 - 0.5  # low-res sample centres in colour pixels
    depth_lo = np.where(x_lo < edge, 1.0, 2.0)[None, :].repeat(10, 0).astype(np.float32)
    up = joint_bilateral_upsample(depth_lo, guide.astype(np.float32))
    assert up.shape == (height, width)
    expected = np.where(np.arange(width) < edge, 1.0, 2.0)[None, :]
    assert np.abs(up - expected).max() < 1e-3


def test_zero_depth_takes_no_part():
    """Holes (0) are left out of the average: a hole inside a 1.5 m plane fills with 1.5; a
    hole larger than the window stays 0."""
    depth = np.full((12, 16), 1.5, np.float32)
    depth[5, 7] = 0
    depth[:, 12:] = 0
    up = joint_bilateral_upsample(depth, np.full((48, 64, 3), 0.3, np.float32))
    assert np.allclose(up[:, :40], 1.5, atol=1e-6)
    assert np.all(up[:, 56:] == 0)


def test_tum_distortion_displacement_is_pixels_at_the_border():
    """The fr1 / fr2 maps at 640 x 480: sub-pixel at the centre, several pixels at the
    corners (the numbers reported in docs/captures.md)."""
    for name, intr in (
        ("freiburg1", Intrinsics(517.306408, 516.469215, 318.643040, 255.313989)),
        ("freiburg2", Intrinsics(520.908620, 521.007327, 325.141442, 249.701764)),
    ):
        d = displacement_px(intr, 640, 480, TUM_DISTORTION[name])
        assert d[240, 320] < 0.5 and d.max() > 3.0


@pytest.mark.parametrize(
    "value, words",
    [("[0.1, 0.2]", "5"), ('"freiburg7"', "unknown preset"), ("[0.1, 0.2, 0, 0, nan]", "finite")],
)
def test_bad_distortion_is_named(tmp_path, value, words):
    path = write_scene(tmp_path, capture={"distortion": value})
    with pytest.raises(mixray.InputError) as err:
        mixray.load_scene(path)
    assert err.value.field == "capture.distortion" and words in err.value.message


def test_max_pixels_through_the_scene_file(tmp_path):
    """[render] max_pixels = 48 fits the 16 x 12 plate to 8 x 6, intrinsics halved about the
    pixel centres; 0 is refused."""
    small = mixray.load_scene(write_scene(tmp_path, render={"max_pixels": 48})).capture
    assert small.shape == (SCENE_H // 2, SCENE_W // 2)
    assert np.isclose(small.intrinsics.fx, 10.0) and np.isclose(small.intrinsics.cx, (8.0 + 0.5) / 2 - 0.5)
    with pytest.raises(mixray.InputError) as err:
        mixray.load_scene(write_scene(tmp_path, render={"max_pixels": 0}))
    assert err.value.field == "render.max_pixels"


def test_the_freiburg1_preset_brings_its_distortion(tmp_path):
    """[sequence] intrinsics = "freiburg1" undoes fr1's distortion at load (the frame equals
    render.lens.undistort of the raw frame); distortion = "none" keeps the raw frame."""
    (tmp_path / "fr1").symlink_to(FR1)
    write_exr(str(tmp_path / "env.exr"), {"": np.ones((8, 16, 3), np.float32)})

    def first_frame(extra):
        path = tmp_path / "seq.toml"
        path.write_text(
            f'[sequence]\npath = "fr1"\nframes = "0:1"\nintrinsics = "freiburg1"\n{extra}\n[envmap]\npath = "env.exr"\n'
        )
        return mixray.load_scene(path).capture

    raw = first_frame('distortion = "none"')
    fixed = first_frame("")
    assert np.array_equal(fixed.color, undistort(raw, TUM_DISTORTION["freiburg1"]).color)
    assert not np.allclose(fixed.color, raw.color)
