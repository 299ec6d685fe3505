"""Where a warm frame's time goes: the demo's frame with one part of the secondary pass
taken out at a time (its answer is then wrong; only the time counts).

  python scripts/frame_ablation.py [SCENE] [--frames N]

Variants, each in its own process (the patches must precede the kernels' compilation):
``full`` the frame as it is; ``no-real`` the real-world trace (the march, and the depth mesh
and planes where it misses) answering "no hit" at once; ``no-virtual`` the virtual
objects' shadow-ray test answering "no hit"; ``mesh`` the real world as the depth mesh
alone (``real_geometry = "mesh"``: Embree instead of the march). Prints each variant's warm
frame median, the execution time of a frame's kernels (Dr.Jit's kernel history) and of the
longest one (the secondary trace of a tile).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

VARIANTS = ("full", "no-real", "no-virtual", "mesh")


def measure(scene_path: str, variant: str, frames: int) -> dict:
    """Warm frame median (s) and the secondary kernels' time (s) of one variant, in this process."""
    from dataclasses import replace

    import drjit as dr
    import mitsuba as mi

    from mixray import Renderer
    from mixray.io.scene_file import load_scene
    from mixray.render import realgeometry, virtual
    from mixray.render.realgeometry import GeometrySettings

    scene = load_scene(scene_path)
    if variant == "no-real":

        def trace(self, origin, direction, active, resolve=None):
            return mi.Bool(False) & active, dr.full(mi.Float, dr.inf, dr.width(active)), mi.Color3f(0.0)

        realgeometry.RealWorld.trace = trace
    elif variant == "no-virtual":

        def hit_distance(self, ray, active):
            return dr.select(active & False, 0.0, dr.inf) + 0.0 * ray.d.x

        virtual.VirtualScene.hit_distance = hit_distance
    elif variant == "mesh":
        scene = replace(scene, geometry=GeometrySettings(mode="mesh", extend_planes=False))
    renderer = Renderer(scene)
    renderer.render(seed=0)
    renderer.render(seed=1)  # kernels compiled and loaded
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # clears it
    times = []
    for seed in range(frames):
        dr.sync_thread()
        t0 = time.perf_counter()
        renderer.render(seed=seed)
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    history = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    kernels_ms = sum(k["execution_time"] for k in history) / frames
    top_ms = max(k["execution_time"] for k in history)
    return {
        "variant": variant,
        "frame_s": statistics.median(times),
        "kernels_s": kernels_ms / 1000,
        "top_s": top_ms / 1000,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene", nargs="?", default=None, help="scene file (default: the demo)")
    parser.add_argument("--frames", type=int, default=5, help="warm frames a variant (median)")
    parser.add_argument("--variant", choices=VARIANTS, help=argparse.SUPPRESS)  # one child process
    args = parser.parse_args()
    if args.scene is None:
        from mixray import demo_scene_path

        args.scene = str(demo_scene_path())
    if args.variant:
        print(json.dumps(measure(args.scene, args.variant, args.frames)))
        return
    for variant in VARIANTS:
        out = subprocess.run(
            [sys.executable, __file__, args.scene, "--frames", str(args.frames), "--variant", variant],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        r = json.loads(out.strip().splitlines()[-1])
        print(
            f"{variant:>10}: frame {r['frame_s']:.3f} s, its kernels {r['kernels_s']:.3f} s, "
            f"the longest {r['top_s']:.3f} s"
        )


if __name__ == "__main__":
    main()
