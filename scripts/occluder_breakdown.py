"""Which real geometry the rays from a ground-truth scene's virtual surfaces disagree on:
the missed occluders (the truth blocks the ray, mixray lets it through) by the true shape
that blocks them, and the false occluders (mixray blocks it, the truth does not) by the part
of mixray's real world that blocks them (the march, the depth mesh, the planes), with the
same rays as ``mixray eval``'s occlusion agreement (``eval.accuracy.virtual_surface_rays``).

    python scripts/occluder_breakdown.py SCENE [--real-geometry hybrid+planes]

SCENE: a folder name under examples/groundtruth (desk, outdoor, curved).
"""

from __future__ import annotations

import argparse
import collections
from dataclasses import replace

import mixray.backend as backend


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene")
    parser.add_argument("--real-geometry", default="hybrid+planes")
    args = parser.parse_args()
    backend.use("cpu")
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from mixray.eval import groundtruth
    from mixray.eval.accuracy import virtual_surface_rays
    from mixray.io.scene_file import load_scene
    from mixray.render.pipeline import Renderer
    from mixray.render.realgeometry import parse_modes

    scene = load_scene(f"examples/groundtruth/{args.scene}/scene.toml")
    renderer = Renderer(replace(scene, geometry=parse_modes(args.real_geometry)[0]))
    origin, d = virtual_surface_rays(renderer.render(seed=1, filtered=False).buffers)
    real = groundtruth.real_scene(groundtruth.SCENES[args.scene])
    si = real.ray_intersect(mi.Ray3f(origin, d))
    ours, _ = renderer.real_world.occlusion(origin, d, mi.Bool(True))
    parts = {"march": renderer.realmap.march(origin, d, mi.Bool(True))[0]}
    geometry = renderer.real_geometry
    if geometry is not None:  # what answers where the march misses, in the tracer's order
        missed = ~parts["march"]
        parts["depth mesh"] = geometry.trace_mesh(origin, d, missed)[0]
        if geometry.planes:
            parts["planes"] = geometry.trace_planes(origin, d, missed & ~parts["depth mesh"])[0]
    shape_bits = dr.reinterpret_array(mi.UInt32, si.shape)
    dr.eval(si.t, shape_bits, ours, *parts.values())
    truth, ours = np.array(si.is_valid()), np.array(ours)
    names = {int(np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s)))[0]): s.id() for s in real.shapes()}
    blocker = np.array(shape_bits)
    n = len(truth)
    print(f"{args.scene}, {args.real_geometry}: {n} rays from the virtual surfaces")
    print(f"missed occluders {np.mean(truth & ~ours):.2%}, by the true shape that blocks them:")
    for name, count in collections.Counter(names.get(int(b), "?") for b in blocker[truth & ~ours]).most_common():
        print(f"  {name}: {count / n:.2%}")
    print(f"false occluders {np.mean(ours & ~truth):.2%}, by what blocks them in mixray:")
    for name, hit in parts.items():
        print(f"  {name}: {np.mean(np.array(hit) & ~truth):.2%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
