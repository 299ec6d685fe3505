"""Regenerate the ground-truth inputs (run: python examples/groundtruth/build.py [--spp N] [--probe]).

For each scene folder here: color.exr (L_cam: Mitsuba path tracing of the real-only scene,
every bounce), depth.exr (exact z-depth through our pixel centres) and groundtruth.exr
(Mitsuba path tracing of real + virtual, every bounce), at 4096 spp by default; probe.exr
(the probe protocol's environment map, eval/probe.py: the real-only scene path traced from
the objects' centre, 512 x 256 at 1024 spp, seeded; ``--probe`` builds only these); and the
shared unit sphere mesh (sphere.obj, 48 x 24 UV sphere with normals).
The real geometry is in mixray.groundtruth.SCENES; virtual objects, environment and camera
in each NAME/scene.toml (whose pose must equal the geometry's camera).
"""

import argparse
import os
import time

import numpy as np

import mixray  # noqa: F401  (sets up libLLVM before mitsuba loads)
from mixray import backend
from mixray.eval import groundtruth, probe
from mixray.io.scene_file import load_scene
from mixray.render.camera import pose_to_matrix

HERE = os.path.dirname(os.path.abspath(__file__))


def write_sphere(path, nu=48, nv=24):
    theta = np.pi * np.arange(nv + 1) / nv
    phi = 2 * np.pi * np.arange(nu + 1) / nu
    t, p = np.meshgrid(theta, phi, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    lines = ["# unit UV sphere (48 x 24) with normals, written by build.py"]
    lines += [f"v {x[0]:.6f} {x[1]:.6f} {x[2]:.6f}" for x in v] + [f"vn {x[0]:.6f} {x[1]:.6f} {x[2]:.6f}" for x in v]
    for j in range(nv):
        for i in range(nu):
            a = j * (nu + 1) + i + 1
            b, c = a + 1, a + nu + 1
            if j > 0:
                lines.append(f"f {a}//{a} {b}//{b} {c}//{c}")
            if j < nv - 1:
                lines.append(f"f {b}//{b} {c + 1}//{c + 1} {c}//{c}")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spp", type=int, default=4096)
    parser.add_argument("--probe", action="store_true", help="build only the probe maps (probe.exr)")
    parser.add_argument("scenes", nargs="*", default=list(groundtruth.SCENES))
    args = parser.parse_args()
    backend.use("cpu")
    write_sphere(os.path.join(HERE, "sphere.obj"))
    for name in args.scenes:
        folder = os.path.join(HERE, name)
        import tomllib

        with open(os.path.join(folder, "scene.toml"), "rb") as fh:
            pose = pose_to_matrix(tomllib.load(fh)["capture"]["pose"])
        assert np.allclose(pose, groundtruth.camera_pose(groundtruth.SCENES[name].pitch_deg), atol=1e-6), name
        t0 = time.perf_counter()
        if not args.probe:
            info = groundtruth.build(name, folder, args.spp)
            print(f"{name}: {info} in {time.perf_counter() - t0:.0f} s")
        t0 = time.perf_counter()
        path = probe.build_probe(name, folder, load_scene(os.path.join(folder, "scene.toml")))
        print(f"{name}: {path} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
