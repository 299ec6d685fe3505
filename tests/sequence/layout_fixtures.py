"""One known synthetic scene written in each capture layout's own conventions: a box in front
of a checkered wall, seen by a camera at a known pose; depth analytic (ray casts in NumPy),
colour from the surfaces' pattern. World frame: OpenCV-like (y down), metres."""

from __future__ import annotations

import json
import os
import zipfile

import imageio.v3 as iio
import numpy as np
from scipy.spatial.transform import Rotation

from mixray.io.images import linear_to_srgb
from mixray.render.camera import Intrinsics, pixel_directions
from mixray.render.resample import scale_intrinsics

WALL_Z = 3.0  # world plane z = 3, facing the camera
BOX_MIN, BOX_MAX = np.array([-0.35, -0.3, 1.4]), np.array([0.25, 0.3, 1.8])
FOREGROUND_M = 2.3  # z-depths below: the box (at most ~1.7 m); the wall lies beyond 2.6 m
TARGET = (640, 480)  # the default max_pixels size
TARGET_INTR = Intrinsics(500.0, 500.0, 319.5, 239.5)
ARKIT_WORLD = np.diag([1.0, -1.0, -1.0, 1.0])  # our world (y down) -> an ARKit world (y up)


def camera_pose() -> np.ndarray:
    """Camera-to-world (OpenCV camera axes): 8 degrees of yaw, 4 of pitch, off the origin."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("yx", [8.0, -4.0], degrees=True).as_matrix()
    m[:3, 3] = (0.1, -0.05, 0.2)
    return m


def render(intr: Intrinsics, width: int, height: int, cam_to_world: np.ndarray):
    """(linear colour H x W x 3, z-depth H x W metres) of the scene."""
    d_cam = pixel_directions(intr, width, height)
    d = d_cam @ cam_to_world[:3, :3].T
    o = cam_to_world[:3, 3]
    t_wall = (WALL_Z - o[2]) / d[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (BOX_MIN - o) / d, (BOX_MAX - o) / d
    t_near = np.minimum(t1, t2).max(-1)
    t_far = np.maximum(t1, t2).min(-1)
    on_box = (t_near <= t_far) & (t_near > 0)
    t = np.where(on_box, t_near, t_wall)
    p = o + t[..., None] * d
    checker = (np.floor(p[..., 0] / 0.25) + np.floor(p[..., 1] / 0.25)) % 2
    wall = np.where(checker[..., None] > 0, 0.35, 0.15) * np.ones(3)
    color = np.where(on_box[..., None], np.array([0.7, 0.08, 0.05]), wall)
    return color.astype(np.float32), (t * d_cam[..., 2]).astype(np.float32)


def foreground(depth_m: np.ndarray) -> np.ndarray:
    return (depth_m > 0) & (depth_m < FOREGROUND_M)


def _srgb8(color):
    return (linear_to_srgb(color) * 255 + 0.5).astype(np.uint8)


def write_tum(folder, intr: Intrinsics, size, cam_to_world):
    """TUM layout: rgb.txt / depth.txt, PNGs (depth / 5000 = metres), groundtruth.txt, camera.txt."""
    os.makedirs(folder / "rgb")
    os.makedirs(folder / "depth")
    color, depth = render(intr, *size, cam_to_world)
    iio.imwrite(folder / "rgb" / "1.000000.png", _srgb8(color))
    iio.imwrite(folder / "depth" / "1.000000.png", np.round(depth * 5000).astype(np.uint16))
    (folder / "rgb.txt").write_text("1.000000 rgb/1.000000.png\n")
    (folder / "depth.txt").write_text("1.000000 depth/1.000000.png\n")
    q = Rotation.from_matrix(cam_to_world[:3, :3]).as_quat()
    row = " ".join(f"{v:.9f}" for v in (*cam_to_world[:3, 3], *q))
    (folder / "groundtruth.txt").write_text(f"0.990000 {row}\n1.010000 {row}\n")
    (folder / "camera.txt").write_text(f"fx {intr.fx}\nfy {intr.fy}\ncx {intr.cx}\ncy {intr.cy}\n")


def write_record3d(path, cam_to_world, size=(1920, 1440), depth_size=(256, 192), low_confidence=None):
    """A .r3d zip: metadata (K column-major, ARKit pose [qx qy qz qw tx ty tz] in a y-up
    world), rgbd/0.jpg, rgbd/0.depth (LZFSE float32 metres), rgbd/0.conf (LZFSE uint8, 2 =
    high; ``low_confidence``: a (rows, cols) slice of depth pixels marked 0 = low)."""
    import lzfse

    (w, h), (dw, dh) = size, depth_size
    intr = scale_intrinsics(TARGET_INTR, w / TARGET[0], h / TARGET[1])
    color, _ = render(intr, w, h, cam_to_world)
    _, depth = render(scale_intrinsics(intr, dw / w, dh / h), dw, dh, cam_to_world)
    k = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1]])
    arkit = ARKIT_WORLD @ cam_to_world @ np.diag([1.0, -1.0, -1.0, 1.0])
    q = Rotation.from_matrix(arkit[:3, :3]).as_quat()
    meta = {"w": w, "h": h, "dw": dw, "dh": dh, "fps": 60, "K": k.T.ravel().tolist(), "poses": [[*q, *arkit[:3, 3]]]}
    conf = np.full((dh, dw), 2, np.uint8)
    if low_confidence is not None:
        conf[low_confidence] = 0
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("metadata", json.dumps(meta))
        z.writestr("rgbd/0.jpg", iio.imwrite("<bytes>", _srgb8(color), extension=".jpg", quality=95))
        z.writestr("rgbd/0.depth", lzfse.compress(depth.astype("<f4").tobytes()))
        z.writestr("rgbd/0.conf", lzfse.compress(conf.tobytes()))
    return meta


def write_open3d(folder, cam_to_world):
    """Open3D layout, written with Open3D's own writers: color/000000.jpg, depth/000000.png
    (millimetres), camera_intrinsic.json, trajectory.log."""
    import open3d as o3d

    os.makedirs(folder / "color")
    os.makedirs(folder / "depth")
    color, depth = render(TARGET_INTR, *TARGET, cam_to_world)
    iio.imwrite(folder / "color" / "000000.jpg", _srgb8(color), quality=95)
    iio.imwrite(folder / "depth" / "000000.png", np.round(depth * 1000).astype(np.uint16))
    i = TARGET_INTR
    intrinsic = o3d.camera.PinholeCameraIntrinsic(*TARGET, i.fx, i.fy, i.cx, i.cy)
    o3d.io.write_pinhole_camera_intrinsic(str(folder / "camera_intrinsic.json"), intrinsic)
    params = o3d.camera.PinholeCameraParameters()
    params.intrinsic, params.extrinsic = intrinsic, np.linalg.inv(cam_to_world)
    trajectory = o3d.camera.PinholeCameraTrajectory()
    trajectory.parameters = [params]
    o3d.io.write_pinhole_camera_trajectory(str(folder / "trajectory.log"), trajectory)


SCANNET_COLOR = Intrinsics(1170.0, 1168.0, 647.5, 483.5)
SCANNET_DEPTH = Intrinsics(577.6, 578.7, 319.5, 239.5)


def scannet_depth_extrinsic() -> np.ndarray:
    """Depth camera to the base (colour) frame: 2.5 cm to the side, turned 1 degree."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("y", 1.0, degrees=True).as_matrix()
    m[:3, 3] = (-0.025, 0.003, 0.001)
    return m


def write_scannet(folder, cam_to_world):
    """ScanNet export: color/0.jpg (1296 x 968), depth/0.png (640 x 480, mm) from a depth
    camera offset from the colour one, intrinsic/ (4 x 4 text), pose/0.txt."""
    for sub in ("color", "depth", "intrinsic", "pose"):
        os.makedirs(folder / sub)
    ext_d = scannet_depth_extrinsic()
    color, _ = render(SCANNET_COLOR, 1296, 968, cam_to_world)
    _, depth = render(SCANNET_DEPTH, 640, 480, cam_to_world @ ext_d)
    iio.imwrite(folder / "color" / "0.jpg", _srgb8(color), quality=95)
    iio.imwrite(folder / "depth" / "0.png", np.round(depth * 1000).astype(np.uint16))
    for name, intr in (("color", SCANNET_COLOR), ("depth", SCANNET_DEPTH)):
        k = np.eye(4)
        k[0, 0], k[1, 1], k[0, 2], k[1, 2] = intr.fx, intr.fy, intr.cx, intr.cy
        np.savetxt(folder / "intrinsic" / f"intrinsic_{name}.txt", k, fmt="%f")
    np.savetxt(folder / "intrinsic" / "extrinsic_color.txt", np.eye(4), fmt="%f")
    np.savetxt(folder / "intrinsic" / "extrinsic_depth.txt", ext_d, fmt="%.9f")
    np.savetxt(folder / "pose" / "0.txt", cam_to_world, fmt="%.9f")


def write_scene_file(folder, sequence_path: str, extra: str = "", render: str = "") -> str:
    """A scene file over a capture (``extra``: more [sequence] lines, ``render``: [render]
    lines) with a white environment and no objects."""
    from mixray.io.images import write_exr

    write_exr(str(folder / "env.exr"), {"": np.ones((8, 16, 3), np.float32)})
    path = folder / "scene.toml"
    path.write_text(
        f'[sequence]\npath = "{sequence_path}"\nfusion = false\n{extra}\n[envmap]\npath = "env.exr"\n[render]\n{render}\n'
    )
    return str(path)
