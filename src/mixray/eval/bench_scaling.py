"""How a frame's time grows with pixels and triangles (``mixray bench --scaling``), and the
peak memory of a 1920 x 1080 frame.

Each record renders in a child process of its own (``python -m mixray.eval.bench_scaling
CONFIG``), so that a size that does not fit fails alone and its peak memory is its own:
the scene's capture resized (colour by area, depth by nearest centre, intrinsics scaled)
and, for the scaling records, its objects replaced by one icosphere (``s`` subdivisions:
20 x 4^s triangles) with radial bumps, of a fixed radius, its lowest point at the first object's
origin, along that object's +y (the demo's Spot stands upright on the desk).
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
from dataclasses import replace

import numpy as np

from .bench_process import own_peak_rss_gib, run_child

RESOLUTIONS = ((320, 240), (640, 480), (1280, 720), (1920, 1080))
SPHERE_RADII_M = {"small": 0.03, "large": 0.12}
TRIANGLE_SUBDIVISIONS = (3, 6, 8)  # 1280, 81920, 1310720 triangles: the 1k / 100k / 1M meshes
TRIANGLE_SCAN_SIZE = (640, 480)
TRIANGLE_SCAN_OBJECT = "large"
DISPLACEMENT = 0.03  # relative radial bumps: the mesh is not a sphere Embree could shortcut
SCALING_REPEATS = 3


def sphere_mesh(path: str, subdivisions: int) -> int:
    """A unit icosphere of ``subdivisions`` with radial bumps, written as binary PLY;
    returns its triangle count."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = mesh.vertices
    bumps = 1 + DISPLACEMENT * np.sin(7 * v[:, 0]) * np.sin(7 * v[:, 1]) * np.sin(7 * v[:, 2])
    trimesh.Trimesh(v * bumps[:, None], mesh.faces, process=False).export(path, file_type="ply")
    return len(mesh.faces)


def _sphere_object(scene, radius_m: float, mesh_path: str):
    from ..render.materials import Material
    from ..render.virtual import Placement, VirtualObject, object_transform

    anchor = scene.objects[0].placement
    up = anchor.matrix()[:3, 1]
    centre = np.asarray(anchor.translate, float) + up / np.linalg.norm(up) * radius_m
    placement = Placement(tuple(centre), (0.0, 0.0, 0.0), radius_m)
    shape = {
        "type": "ply",
        "filename": mesh_path,
        "to_world": object_transform(placement.translate, placement.rotate, placement.scale),
    }
    return VirtualObject.single(shape, Material(albedo=(0.7, 0.7, 0.7)), name="sphere", placement=placement)


def render_record(config: dict) -> dict:
    """A scaling record, in this process: ``config`` = scene, width, height, repeats and
    optionally sphere = {subdivisions, radius_m} (else the scene's own objects)."""
    from .. import backend

    backend.use(config.get("device", "cpu"))
    from ..io.scene_file import load_scene
    from ..render.pipeline import Renderer
    from ..render.resample import resize_color, resize_depth, scale_intrinsics
    from ..timing import warm_times

    scene = load_scene(config["scene"])
    w, h = config["width"], config["height"]
    c = scene.capture
    h0, w0 = c.shape
    capture = replace(
        c,
        color=resize_color(c.color, w, h),
        depth_m=resize_depth(c.depth_m, w, h),
        intrinsics=scale_intrinsics(c.intrinsics, w / w0, h / h0),
    )
    record = {"width": w, "height": h, "pixels": w * h}
    with tempfile.TemporaryDirectory(prefix="mixray-scaling-") as tmp:
        objects = scene.objects
        if config.get("sphere"):
            mesh = os.path.join(tmp, "sphere.ply")
            record["triangles"] = sphere_mesh(mesh, config["sphere"]["subdivisions"])
            record.update(config["sphere"])
            objects = [_sphere_object(scene, record["radius_m"], mesh)]
        renderer = Renderer(replace(scene, capture=capture, objects=objects))
        record["triangles"] = record.get("triangles") or sum(
            s.face_count() for s in renderer.virtual.scene.shapes() if s.is_mesh()
        )
        seeds = iter(range(10**6))
        # Frames are not kept: the peak memory is of the frame being rendered and the one before.
        times, frame = warm_times(lambda: renderer.render(seed=next(seeds)), config["repeats"])
    record.update(
        footprint=float(np.mean(1 - frame.buffers.M)),  # the fraction of pixels the object covers
        culled_fraction=float(frame.culled.mean()) if frame.culled is not None else 0.0,
        frame_s_median=statistics.median(times) if times else None,
        frame_s_all=times,
        setup_s=float(sum(renderer.setup_timings.values())),
        peak_rss_gib=own_peak_rss_gib(),
    )
    return record


def child_record(config: dict, timeout_s: float = 1800.0) -> dict:
    """``render_record`` in a child process (whose record carries its own peak memory) and
    the child's wall time; a child that fails gives a record with its ``error`` instead."""
    run = run_child([sys.executable, "-m", __name__, json.dumps(config)], timeout_s)
    if run.error():
        w, h = config["width"], config["height"]
        return {
            "width": w,
            "height": h,
            "pixels": w * h,
            **config.get("sphere", {}),
            "error": run.error(),
        }
    record = json.loads(run.stdout.strip().splitlines()[-1])
    return {**record, "process_s": run.wall_s}


def peak_memory_1080p(scene_path: str, device: str = "cpu") -> dict:
    """Peak resident memory (GiB) of a child rendering one filtered 1920 x 1080 frame of the
    scene (its capture resized, its own objects), and that record."""
    record = child_record({"scene": str(scene_path), "width": 1920, "height": 1080, "repeats": 0, "device": device})
    return {
        "peak_memory_1080p_gb": record.get("peak_rss_gib") if "error" not in record else None,
        "memory_1080p": record,
    }


def _slope(x, y) -> float | None:
    """The exponent b of y = a x^b, least squares in log-log (None under two points)."""
    ok = [(a, b) for a, b in zip(x, y) if a and b]
    if len(ok) < 2:
        return None
    return float(np.polyfit(np.log([a for a, _ in ok]), np.log([b for _, b in ok]), 1)[0])


def scaling(scene_path: str, device: str = "cpu", progress=None) -> dict:
    """The scaling records (every resolution with a small and a large sphere of the 1k mesh;
    the 100k and 1M meshes at TRIANGLE_SCAN_SIZE with the large one), the fitted exponents
    and the ratios the speed issue's targets read."""
    plan = [("pixels", name, wh, TRIANGLE_SUBDIVISIONS[0]) for name in SPHERE_RADII_M for wh in RESOLUTIONS]
    plan += [("triangles", TRIANGLE_SCAN_OBJECT, TRIANGLE_SCAN_SIZE, s) for s in TRIANGLE_SUBDIVISIONS[1:]]
    records = []
    for scan, name, (w, h), subdivisions in progress(plan) if progress else plan:
        sphere = {"subdivisions": subdivisions, "radius_m": SPHERE_RADII_M[name]}
        config = {"scene": str(scene_path), "width": w, "height": h, "repeats": SCALING_REPEATS, "device": device}
        records.append({"scan": scan, "object": name, **child_record({**config, "sphere": sphere})})

    def time_of(name, wh, subdivisions):
        hit = [
            r
            for r in records
            if r["object"] == name and (r["width"], r["height"]) == wh and r.get("subdivisions") == subdivisions
        ]
        return hit[0].get("frame_s_median") if hit else None

    fits = {}
    for name in SPHERE_RADII_M:
        rows = [r for r in records if r["scan"] == "pixels" and r["object"] == name]
        fits[f"exponent_pixels_{name}"] = _slope([r["pixels"] for r in rows], [r.get("frame_s_median") for r in rows])
    rows = [
        r for r in records if r["object"] == TRIANGLE_SCAN_OBJECT and (r["width"], r["height"]) == TRIANGLE_SCAN_SIZE
    ]
    fits["exponent_triangles"] = _slope([r.get("triangles") for r in rows], [r.get("frame_s_median") for r in rows])
    small_1080, small_480 = (time_of("small", wh, TRIANGLE_SUBDIVISIONS[0]) for wh in ((1920, 1080), (640, 480)))
    fits["small_1080p_over_480p"] = small_1080 / small_480 if small_1080 and small_480 else None
    t_1m, t_1k = (
        time_of(TRIANGLE_SCAN_OBJECT, TRIANGLE_SCAN_SIZE, s)
        for s in (TRIANGLE_SUBDIVISIONS[-1], TRIANGLE_SUBDIVISIONS[0])
    )
    fits["triangles_1m_over_1k"] = t_1m / t_1k if t_1m and t_1k else None
    return {"scaling": records, "scaling_fits": fits}


def plot_scaling(result: dict, path: str) -> str:
    """Frame time against pixels (per object size) and against triangles, log-log, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [r for r in result["scaling"] if r.get("frame_s_median")]
    fits = result["scaling_fits"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name in SPHERE_RADII_M:
        rows = [r for r in records if r["scan"] == "pixels" and r["object"] == name]
        footprint = statistics.median(r["footprint"] for r in rows) if rows else 0
        exponent = fits.get(f"exponent_pixels_{name}")
        label = f"{name} sphere ({footprint:.1%} of the frame)" + (f", exponent {exponent:.2f}" if exponent else "")
        a.loglog([r["pixels"] for r in rows], [r["frame_s_median"] for r in rows], "o-", label=label)
    a.set_xlabel("pixels")
    a.set_ylabel("frame time (s), warm median")
    a.set_title("time vs pixels (1k-triangle sphere)")
    a.legend(fontsize=8)
    rows = sorted(
        (r for r in records if r["object"] == TRIANGLE_SCAN_OBJECT and (r["width"], r["height"]) == TRIANGLE_SCAN_SIZE),
        key=lambda r: r["triangles"],
    )
    exponent = fits.get("exponent_triangles")
    b.loglog(
        [r["triangles"] for r in rows],
        [r["frame_s_median"] for r in rows],
        "s-",
        label=f"{TRIANGLE_SCAN_OBJECT} sphere" + (f", exponent {exponent:.3f}" if exponent is not None else ""),
    )
    b.set_xlabel("triangles")
    b.set_title(f"time vs triangles ({TRIANGLE_SCAN_SIZE[0]} x {TRIANGLE_SCAN_SIZE[1]})")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(json.dumps(render_record(json.loads(sys.argv[1]))))
