"""Times the demo frame (or a scene's) under Dr.Jit's own LLVM target and under mixray's
tuned one (``backend.tune_llvm_target``), alternated in one process, so that the machine's
drift falls on both alike; prints each target's warm frame times and their medians.

    python scripts/llvm_target_bench.py [SCENE] [--rounds N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import mixray.backend as backend


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", nargs="?", default="src/mixray/data/desk/scene.toml")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    os.environ["MIXRAY_LLVM_TARGET"] = "default"  # start from Dr.Jit's own choice
    backend.use("cpu")
    import drjit as dr

    from mixray.io.scene_file import load_scene
    from mixray.render.pipeline import Renderer

    own = backend.llvm_target()
    os.environ["MIXRAY_LLVM_TARGET"] = "auto"
    tuned = backend.tune_llvm_target()
    if own is None or tuned == own:
        print(f"nothing to compare: the target stays {own}")
        return 0
    targets = {"Dr.Jit's": own, "tuned (+fast-gather)": tuned}
    renderer = Renderer(load_scene(args.scene))
    times: dict[str, list[float]] = {name: [] for name in targets}
    for _ in range(args.rounds + 1):  # the first round compiles (or loads) each target's kernels
        for name, target in targets.items():
            backend.set_llvm_target(target)
            renderer.render(seed=0)
            dr.sync_thread()
            t0 = time.perf_counter()
            renderer.render(seed=1)
            dr.sync_thread()
            times[name].append(time.perf_counter() - t0)
    print(f"{own.cpu}: warm frame of {args.scene}, {args.rounds} alternated rounds")
    for name, ts in times.items():
        print(f"  {name}: median {statistics.median(ts[1:]):.3f} s  {[round(t, 3) for t in ts[1:]]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
