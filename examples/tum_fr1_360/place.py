"""How examples/tum_fr1_360/scene.toml's numbers were derived (run: python place.py).

TUM's motion-capture world frame is not gravity-aligned by construction. Here:
1. planes are fitted to the desk top (frame 0, rows 280-340, columns 240-320) and to the
   floor (rows 300-440, columns 460-600), back-projected and moved to the world frame with
   the ground-truth pose; both normals lie within 2.5 degrees of world +z, so "up" is their
   mean (the world is z-up up to that tilt);
2. Spot stands on the desk plane where pixel (300, 300) of frame 0 meets it, its up axis
   (+y in the OBJ) along "up", its head (-z in the OBJ) turned towards world -y;
3. the environment's zenith goes to "up" (``envmap.up``).
"""

import numpy as np
from scipy.spatial.transform import Rotation

import mixray  # noqa: F401  (sets up libLLVM before mitsuba loads)
from mixray.render.camera import backproject
from mixray.render.capture import load_depth
from mixray.sequence.loaders import TUM_INTRINSICS, load_tum_sequence

INTR = TUM_INTRINSICS["freiburg1"]
SPOT_FOOT_Y = -0.74  # lowest y of spot.obj (its hooves)
SCALE = 0.14


def world_plane(points_world):
    centre = np.median(points_world, axis=0)
    normal = np.linalg.svd(points_world - centre)[2][2]
    return centre, normal * np.sign(normal[2])


def main():
    frame = load_tum_sequence(".")[0]
    pts = backproject(load_depth(frame.depth_path, 5000.0), INTR)
    pose = frame.cam_to_world

    def region(rows, cols):
        p = pts[rows, cols].reshape(-1, 3)
        p = p[p[:, 2] > 0]
        return p @ pose[:3, :3].T + pose[:3, 3]

    desk_centre, desk_n = world_plane(region(slice(280, 340), slice(240, 320)))
    _, floor_n = world_plane(region(slice(300, 440), slice(460, 600)))
    up = desk_n + floor_n
    up /= np.linalg.norm(up)
    ray_cam = np.array([(300 - INTR.cx) / INTR.fx, (300 - INTR.cy) / INTR.fy, 1.0])
    origin, ray = pose[:3, 3], pose[:3, :3] @ ray_cam
    foot = origin + ray * ((desk_centre - origin) @ desk_n) / (ray @ desk_n)
    head = np.array([0.0, -1.0, 0.0])
    head -= (head @ up) * up
    head /= np.linalg.norm(head)
    obj = np.stack([np.cross(up, -head), up, -head], axis=1)  # columns: images of x, y, z
    translate = foot - obj @ np.array([0, SPOT_FOOT_Y * SCALE, 0])
    tilt = lambda n: np.degrees(np.arccos(abs(n[2])))  # noqa: E731
    print(
        f"desk normal {desk_n.round(4).tolist()} ({tilt(desk_n):.1f} deg from +z), "
        f"floor normal {floor_n.round(4).tolist()} ({tilt(floor_n):.1f} deg)"
    )
    print(f"envmap up = {up.round(4).tolist()}")
    print(f"translate = {translate.round(4).tolist()}")
    print(f"rotate = {Rotation.from_matrix(obj).as_euler('xyz', degrees=True).round(2).tolist()}")


if __name__ == "__main__":
    main()
