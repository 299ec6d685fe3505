"""Warm trace time of the demo frame traced whole and in tiles of a few row counts (the
viewer's interruptible full frames, docs/view.md): three runs each, medians printed (s).

    python scripts/tile_timing.py [ROWS ...]
"""

from __future__ import annotations

import statistics
import sys
import time

import drjit as dr

from mixray import Renderer, demo_scene_path
from mixray.io.scene_file import load_scene
from mixray.render.tracer import Tiling


def main(rows_list: list[int]) -> None:
    renderer = Renderer(load_scene(str(demo_scene_path())))
    settings = renderer.trace_settings()

    def run(rows):
        renderer.tiling = None if rows is None else Tiling(rows, lambda: None)
        t0 = time.perf_counter()
        dr.eval(renderer.trace(settings))
        dr.sync_thread()
        return time.perf_counter() - t0

    for rows in [None, *rows_list]:
        run(rows)  # warm: kernels compiled or loaded from the cache
        times = [run(rows) for _ in range(3)]
        print(f"{'whole' if rows is None else f'{rows} rows'}: {statistics.median(times):.3f} s")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [8, 16, 20, 24, 32, 40])
