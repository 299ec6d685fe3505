"""``mixray bench``: warm frame times, virtual ray throughput against Mitsuba's raw ray_test,
and the peer a user would otherwise run (Mitsuba's path integrator on a mesh of the depth).

All figures come from one process, warm (kernels compiled and cached before timing), with
``dr.sync_thread()`` around every clock read. Medians over ``repeats`` runs.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from .pipeline import Renderer, timed


def _median_times(fn, repeats: int) -> list[float]:
    import drjit as dr

    fn()  # warm-up: JIT compilation / kernel cache
    times = []
    for _ in range(repeats):
        dr.sync_thread()
        t0 = time.perf_counter()
        fn()
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    return times


def count_virtual_rays(renderer: Renderer, seed: int = 0) -> tuple[int, float]:
    """(rays cast against the virtual scene in one frame, seconds spent in those casts).

    The casts are timed one by one with their inputs evaluated beforehand, so the time is
    Embree's (or OptiX's) work alone.
    """
    import drjit as dr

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
            with timed(t, "cast"):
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
    import drjit as dr
    import mitsuba as mi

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

    return n_rays / statistics.median(_median_times(cast, repeats))


def depth_mesh(renderer: Renderer, max_edge_ratio: float = 0.05):
    """The filled depth map as a Mitsuba triangle mesh (world frame), its pixel colours as
    diffuse albedo (L_cam / max, a plausible guess; it only has to cost the same). Triangles
    across depth edges (an edge longer than ``max_edge_ratio`` x depth) are dropped."""
    import mitsuba as mi

    from .realworld import backproject

    rm = renderer.realmap
    h, w = rm.height, rm.width
    p_cam = backproject(rm.depth_filled_m, rm.intr).reshape(-1, 3)
    p = p_cam @ rm.cam_to_world[:3, :3].T + rm.cam_to_world[:3, 3]
    idx = np.arange(h * w).reshape(h, w)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    z = rm.depth_filled_m.ravel()
    edge = np.max(np.stack([np.linalg.norm(p[faces[:, i]] - p[faces[:, (i + 1) % 3]], axis=1) for i in range(3)]), axis=0)
    faces = faces[edge < max_edge_ratio * z[faces].min(axis=1)]
    mesh = mi.Mesh("real_world", h * w, len(faces), has_vertex_normals=False, has_vertex_texcoords=False)
    mesh.add_attribute("vertex_color", 3, (renderer.scene.capture.color.reshape(-1, 3) /
                                           max(float(renderer.scene.capture.color.max()), 1e-6)).ravel().tolist())
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(p.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params.update()
    mesh.set_bsdf(mi.load_dict({"type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}))
    return mesh


def peer_scene(renderer: Renderer, spp: int = 16):
    """Real mesh + virtual objects + the environment, seen by the capture's pinhole camera."""
    import mitsuba as mi

    from .virtual import load_shape

    from .groundtruth import mitsuba_envmap, mitsuba_sensor

    s = renderer.scene
    intr, (h, w) = s.capture.intrinsics, s.capture.shape
    objects = {f"object_{i}": load_shape(o) for i, o in enumerate(s.objects)}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 3},
        "sensor": mitsuba_sensor(intr, s.capture.cam_to_world, w, h, spp),
        "env": mitsuba_envmap(s.environment),
        "real": depth_mesh(renderer),
        **objects,
    })


def run_bench(scene_path, repeats: int = 5, peer: bool = True) -> dict:
    import drjit as dr
    import mitsuba as mi

    import mixray

    scene = mixray.load_scene(scene_path)
    renderer = Renderer(scene)
    stage_runs: list[dict] = []

    def frame():
        stage_runs.append(renderer.render(seed=len(stage_runs), filtered=True).timings_s)

    frame_times = _median_times(frame, repeats)
    stage_runs = stage_runs[1:]  # drop the warm-up
    stages = {k: statistics.median(r[k] for r in stage_runs) for k in ("trace", "filter", "composite")}
    rays, ray_seconds = count_virtual_rays(renderer)
    h, w = scene.capture.shape
    result = {
        "scene": str(scene_path), "variant": mi.variant(), "resolution": [w, h],
        "samples": {"aa": scene.trace.aa, "secondary": scene.trace.secondary},
        "repeats": repeats, "warm": True,
        "frame_s_median": statistics.median(frame_times), "frame_s_all": frame_times,
        "stages_s": stages, "setup_s": renderer.setup_timings,
        "virtual_rays_per_frame": rays,
        "virtual_rays_per_s": rays / ray_seconds if ray_seconds > 0 else None,
        "raw_ray_test_per_s": raw_ray_test_rate(renderer, max(rays, 1), repeats) if not renderer.virtual.empty else None,
    }
    if result["virtual_rays_per_s"] and result["raw_ray_test_per_s"]:
        result["virtual_vs_raw"] = result["virtual_rays_per_s"] / result["raw_ray_test_per_s"]
    if peer:
        mts = peer_scene(renderer, spp=16)

        def peer_frame():
            dr.eval(mi.render(mts, spp=16, seed=len(stage_runs)))

        result["peer_path16_s"] = statistics.median(_median_times(peer_frame, max(1, min(repeats, 3))))
        result["frame_vs_peer"] = result["frame_s_median"] / result["peer_path16_s"]
    return result
