"""``mixray bench``: warm frame times, virtual ray throughput against Mitsuba's raw ray_test,
the peer a user would otherwise run (Mitsuba's path integrator on a mesh of the depth), and
with ``profile`` the time of each stage's sections.

All figures come from one process, warm (kernels compiled and cached before timing), with
``dr.sync_thread()`` around every clock read. Medians over ``repeats`` runs.
"""

from __future__ import annotations

import statistics

import drjit as dr
import mitsuba as mi

from ..io.scene_file import load_scene
from ..render.pipeline import Renderer
from ..timing import stage_timer, warm_times
from .peers import peer_scene


def count_virtual_rays(renderer: Renderer, seed: int = 0) -> tuple[int, float]:
    """(rays cast against the virtual scene in one frame, seconds spent in those casts).

    The casts are timed one by one with their inputs evaluated beforehand, so the time is
    Embree's (or OptiX's) work alone.
    """
    virtual = renderer.virtual
    stats = {"rays": 0, "seconds": 0.0}
    originals = {}

    def instrument(name):
        fn = getattr(virtual, name)
        originals[name] = fn

        def timed_cast(ray, active):
            dr.eval(ray, active)
            if dr.width(active) > 1:
                stats["rays"] += int(dr.count(active)[0])
            elif bool(active[0]):  # a scalar True mask: every ray is cast
                stats["rays"] += dr.width(ray.d)
            t = {}
            with stage_timer(t, "cast"):
                out = fn(ray, active)
                dr.eval(out)
            stats["seconds"] += t["cast"]
            return out

        setattr(virtual, name, timed_cast)

    for name in ("intersect", "hit_distance"):
        instrument(name)
    try:
        renderer.render(seed=seed, filtered=True)  # warm-up: the split kernels compile
        stats.update(rays=0, seconds=0.0)
        renderer.render(seed=seed, filtered=True)
    finally:
        for name, fn in originals.items():
            setattr(virtual, name, fn)
    return stats["rays"], stats["seconds"]


def raw_ray_test_rate(renderer: Renderer, n_rays: int, repeats: int) -> float:
    """Mitsuba ray_test alone on ``n_rays`` random rays aimed through the virtual objects."""
    bbox = renderer.virtual.scene.bbox()
    centre, extent = bbox.center(), bbox.extents()
    rng = mi.PCG32(n_rays, initstate=7)
    u = lambda: rng.next_float32() - 0.5  # noqa: E731
    origin = mi.Point3f(centre.x + u() * extent.x * 2, centre.y + u() * extent.y * 2, centre.z + u() * extent.z * 2)
    direction = mi.warp.square_to_uniform_sphere(mi.Point2f(rng.next_float32(), rng.next_float32()))
    ray = mi.Ray3f(origin, direction)
    dr.eval(ray)

    def cast():
        dr.eval(renderer.virtual.scene.ray_test(ray))

    return n_rays / statistics.median(warm_times(cast, repeats)[0])


def profile_sections(renderer: Renderer, repeats: int) -> dict:
    """Median wall time (s) of each section of a frame over ``repeats`` warm frames, each
    section synchronised (which costs the frame the overlap of its kernels): the tracer's
    primary, secondary and footprint samples and reduction, the filter's bands, real and
    virtual kinds, merge and copies out, the composite."""
    runs: list[dict] = []

    def frame():
        sections: dict = {}
        timings = renderer.render(seed=len(runs), filtered=True, profile=sections).timings_s
        runs.append({**sections, "composite": timings["composite"]})

    warm_times(frame, repeats)
    runs = runs[1:]  # the warm-up
    return {k: statistics.median(r.get(k, 0.0) for r in runs) for k in runs[0]}


def run_bench(scene_path, repeats: int = 5, peer: bool = True, profile: bool = False) -> dict:
    """The benchmark's JSON record for the scene file ``scene_path`` (see the module docstring)."""
    scene = load_scene(scene_path)
    renderer = Renderer(scene)
    stage_runs: list[dict] = []

    def frame():
        stage_runs.append(renderer.render(seed=len(stage_runs), filtered=True).timings_s)

    frame_times, _ = warm_times(frame, repeats)
    stage_runs = stage_runs[1:]  # drop the warm-up
    stages = {k: statistics.median(r[k] for r in stage_runs) for k in ("trace", "filter", "composite")}
    rays, ray_seconds = count_virtual_rays(renderer)
    h, w = scene.capture.shape
    result = {
        "scene": str(scene_path),
        "variant": mi.variant(),
        "resolution": [w, h],
        "samples": {"aa": scene.trace.aa, "secondary": scene.trace.secondary},
        "repeats": repeats,
        "warm": True,
        "frame_s_median": statistics.median(frame_times),
        "frame_s_all": frame_times,
        "stages_s": stages,
        "setup_s": renderer.setup_timings,
        "virtual_rays_per_frame": rays,
        "virtual_rays_per_s": rays / ray_seconds if ray_seconds > 0 else None,
        "raw_ray_test_per_s": raw_ray_test_rate(renderer, max(rays, 1), repeats)
        if not renderer.virtual.empty
        else None,
    }
    if result["virtual_rays_per_s"] and result["raw_ray_test_per_s"]:
        result["virtual_vs_raw"] = result["virtual_rays_per_s"] / result["raw_ray_test_per_s"]
    if profile:
        result["profile_s"] = profile_sections(renderer, repeats)
    if peer:
        mts = peer_scene(renderer, spp=16)

        def peer_frame():
            dr.eval(mi.render(mts, spp=16, seed=len(stage_runs)))

        result["peer_path16_s"] = statistics.median(warm_times(peer_frame, max(1, min(repeats, 3)))[0])
        result["frame_vs_peer"] = result["frame_s_median"] / result["peer_path16_s"]
    return result
