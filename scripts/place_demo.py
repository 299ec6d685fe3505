"""How the demo scene's placement numbers were derived (run: python scripts/place_demo.py).

1. Fit a plane to the real desk (back-projected depth, rows 300-380, columns 250-360).
2. Spot stands on that plane at pixel (300, 350), its up axis (+y in the OBJ) along the
   desk normal, its head turned 35 degrees from camera-left towards the camera; scale 0.14
   makes it ~17 cm tall, a toy beside the ~10 cm mug.
3. The environment's zenith (-y in its frame) goes to the desk normal (gravity up: the
   camera looks down ~31 degrees), and it is turned about that axis (yaw) so that its
   daylight window lies behind the desk, on the left, where the TUM hall's windows are.
"""

import numpy as np
from scipy.spatial.transform import Rotation

import mixray  # noqa: F401  (sets up libLLVM before mitsuba loads)
from mixray.io.bundled import demo_folder
from mixray.render.camera import Intrinsics, backproject
from mixray.render.capture import load_depth
from mixray.render.realworld import bilateral_depth, fill_holes

INTR = Intrinsics(520.908620, 521.007327, 325.141442, 249.701764)
SPOT_FOOT_Y = -0.74  # lowest y of spot.obj (its hooves)
SCALE = 0.14
YAW_ENV_DEG = -150.0
HEAD_TURN_DEG = 35.0


def main():
    depth = bilateral_depth(fill_holes(load_depth(str(demo_folder() / "depth.png"), 5000.0)))
    pts = backproject(depth, INTR)
    region = pts[300:380, 250:360].reshape(-1, 3)
    centre = region.mean(0)
    up = np.linalg.svd(region - centre)[2][2]
    up = up if up @ centre < 0 else -up  # the normal facing the camera is "up" for a desk
    # Spot's foot point: pixel (300, 350) on the fitted plane.
    ray = np.array([(300 - INTR.cx) / INTR.fx, (350 - INTR.cy) / INTR.fy, 1.0])
    foot = ray * ((centre @ up) / (ray @ up))

    def on_plane(v):
        v = v - (v @ up) * up
        return v / np.linalg.norm(v)

    left, toward_cam = on_plane(np.array([-1.0, 0, 0])), on_plane(np.array([0, 0, -1.0]))
    a = np.radians(HEAD_TURN_DEG)
    head = np.cos(a) * left + np.sin(a) * toward_cam
    # Spot's head points along -z in the OBJ.
    obj = np.stack([np.cross(up, -head), up, -head], axis=1)  # columns: images of x, y, z
    translate = foot - obj @ np.array([0, SPOT_FOOT_Y * SCALE, 0])
    b = np.radians(YAW_ENV_DEG)
    forward = on_plane(np.array([0, 0, 1.0]))
    forward = np.cos(b) * forward + np.sin(b) * np.cross(up, forward)
    env = np.stack([np.cross(-up, forward), -up, forward], axis=1)
    print(f"desk plane: centre {centre.round(4).tolist()} normal {up.round(4).tolist()}")
    print(f"translate = {translate.round(4).tolist()}")
    print(f"rotate = {Rotation.from_matrix(obj).as_euler('xyz', degrees=True).round(2).tolist()}")
    print(f"envmap rotation = {Rotation.from_matrix(env).as_euler('xyz', degrees=True).round(2).tolist()}")


if __name__ == "__main__":
    main()
