"""Influence culling's reach on scene files: the fraction of pixels it leaves to the plate.

    python scripts/culled_fraction.py SCENE.toml [SCENE.toml ...] [--tolerance 0.002 0.02]

Prints one line per scene and tolerance (docs/method/culling.md): the culled fraction of the
scene's first frame and the seconds the region took.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import mixray
from mixray.render.culling import CullSettings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="+")
    parser.add_argument("--tolerance", type=float, nargs="+", default=[0.002, 0.02])
    args = parser.parse_args()
    for path in args.scenes:
        scene = mixray.load_scene(path)
        for tolerance in args.tolerance:
            renderer = mixray.Renderer(dataclasses.replace(scene, cull=CullSettings(True, tolerance)))
            start = time.perf_counter()
            region = renderer.cull_region()
            seconds = time.perf_counter() - start
            print(f"{path}: tolerance {tolerance:g}: culled {region.culled_fraction:.1%} ({seconds:.2f} s)")


if __name__ == "__main__":
    main()
