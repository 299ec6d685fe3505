"""Influence culling on converged buffers (issue 21's check): per scene, the composite of
N unfiltered 16-spp frames accumulated (N x 16 spp) with culling and without, at the same
seeds; the largest change culling causes, per channel over the allowed max(tolerance L_cam,
floor) (<= 1: within the tolerance), over the culled pixels and over all pixels.

    python scripts/culling_safety.py SCENE.toml [SCENE.toml ...] [--frames 16]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

import mixray
from mixray.eval.filter_quality import mean_frames
from mixray.render.composite import composite
from mixray.render.culling import CullSettings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="+")
    parser.add_argument("--frames", type=int, default=16)
    args = parser.parse_args()
    for path in args.scenes:
        scene = mixray.load_scene(path)
        settings = CullSettings(True)
        renderer = mixray.Renderer(dataclasses.replace(scene, cull=settings))
        region = renderer.cull_region()
        plate, exposure = renderer.scene.capture.color, renderer.exposure
        culled_buffers = mean_frames(renderer, range(args.frames), cull=True)[1]
        with_cull = composite(culled_buffers, plate, exposure, region.influence)[0]
        without = mean_frames(renderer, range(args.frames), cull=False)[0]
        allowed = np.maximum(settings.tolerance * plate, settings.floor)
        ratio = np.abs(with_cull - without) / allowed
        culled = ~region.influence
        print(
            f"{path}: {args.frames * 16} spp, culled {culled.mean():.1%}; max change / allowed: "
            f"culled pixels {ratio[culled].max() if culled.any() else 0.0:.3f}, all pixels {ratio.max():.3f}"
        )


if __name__ == "__main__":
    main()
