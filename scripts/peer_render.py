"""The Mitsuba peer as a user would run it: one command from a scene file to a PNG.

    python scripts/peer_render.py src/mixray/data/desk/scene.toml --out out/peer.png [--spp 16]

It reads the same inputs as ``mixray render`` (``io.scene_file.load_scene``), fills and
smooths the depth as mixray's real-world map does, builds the peer of ``eval.peers`` (the
depth map as a triangle mesh, the objects, the environment, Mitsuba ``path`` at max depth
3) and writes its render as an 8-bit sRGB PNG (environment radiance times the scene's
exposure, or 1 where the scene leaves it "auto"). ``mixray bench`` times this whole process
as ``peer_command_s``.
"""

from __future__ import annotations

import argparse
import sys

import mixray  # noqa: F401  (sets up libLLVM before mitsuba loads)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="scene file (TOML) with a [capture] table")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--spp", type=int, default=16, help="samples per pixel (default 16)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    args = ap.parse_args(argv)

    from mixray import backend

    backend.use(args.device)
    import numpy as np

    from mixray.errors import InputError
    from mixray.eval.peers import peer_scene
    from mixray.io.atomic import atomic_file
    from mixray.io.images import write_png
    from mixray.io.scene_file import load_scene
    from mixray.render.realworld import single_frame_surface

    try:
        scene = load_scene(args.scene)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import mitsuba as mi

    capture = scene.capture
    surface = single_frame_surface(capture.depth_m, capture.intrinsics)  # filled and smoothed as mixray's map
    image = np.array(
        mi.render(peer_scene(scene, surface.depth_m, spp=args.spp), spp=args.spp, seed=args.seed), np.float32
    )
    with atomic_file(args.out) as tmp:
        write_png(tmp, image * (capture.exposure or 1.0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
