"""``mixray bench``: what a user waits for, timed in one process, warm (kernels compiled and
cached before timing), with ``dr.sync_thread()`` around every clock read, medians over
``repeats`` runs:

* a frame (trace + filter + composite), a new capture of the same scene (its files read
  to the composite in memory), an object moved (to the new composite), a new scene's
  set-up, per ``real_geometry`` mode;
* the frame's own virtual rays, cast again through Mitsuba alone (``ray_test`` for its
  shadow rays, ``ray_intersect_preliminary`` for its closest-hit rays);
* the peer a user would otherwise run (Mitsuba ``path``, 16 spp, max depth 3, on a mesh of
  the depth map), alone and followed by OIDN on its albedo and normal AOVs;
* with ``profile``, the time of each stage's sections.

A ``[sequence]`` scene with fusion is timed as ``render-seq`` renders it: each frame's map
is the fused surface at its pose, so the hybrid modes trace the fused mesh.

Whole-process timings (``command_s``, ``peer_command_s``, peak memory, scaling) are in
``eval.bench_process`` and ``eval.bench_scaling``.
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass, field, replace

import drjit as dr
import mitsuba as mi

from .. import backend
from ..io.scene_file import load_scene
from ..render.pipeline import Renderer
from ..render.realgeometry import GeometrySettings, mode_label, parse_modes
from ..render.virtual import Placement
from ..sequence.batch import frame_surface, fuse
from ..timing import stage_timer, warm_times
from .bench_process import command_timings
from .bench_scaling import peak_memory_1080p, scaling
from .peers import oidn, peer_scene, render_with_aovs

# The real-geometry modes the bench compares by default: the default mode (hybrid with the
# extended planes) first, the paper's screen-space march alone, and hybrid without planes.
DEFAULT_MODES = (mode_label(GeometrySettings()), "screen", "hybrid")
EDIT_STEP_M = 0.01  # an edit moves the first object this far along world x and back
PEER_SPP = 16


@dataclass
class VirtualRays:
    """The rays one frame cast against the virtual scene, as (ray, active) pairs: the
    shadow rays (``hit_distance``) and the closest-hit rays (``intersect``), with their
    counts (active lanes) and the seconds the tracer's casts took."""

    shadow: list = field(default_factory=list)
    closest: list = field(default_factory=list)
    shadow_rays: int = 0
    closest_rays: int = 0
    seconds: float = 0.0


def _active_count(ray, active) -> int:
    if isinstance(active, bool) or dr.width(active) == 1:  # a scalar mask: all rays or none
        return dr.width(ray.d) if bool(active if isinstance(active, bool) else active[0]) else 0
    return int(dr.count(active)[0])


def frame_rays(renderer: Renderer, seed: int = 0) -> VirtualRays:
    """The virtual rays of one warm frame, captured by instrumenting the renderer's
    ``VirtualScene.hit_distance`` and ``intersect``. Each cast is timed alone with its
    inputs evaluated beforehand, so ``seconds`` is Embree's (or OptiX's) work."""
    virtual = renderer.virtual
    captured = [VirtualRays()]  # replaced after the warm-up

    def instrument(name, kind):
        fn = getattr(virtual, name)

        def timed_cast(ray, active):
            dr.eval(ray, active)
            rays = captured[0]
            getattr(rays, kind).append((ray, active))
            setattr(rays, f"{kind}_rays", getattr(rays, f"{kind}_rays") + _active_count(ray, active))
            t: dict = {}
            with stage_timer(t, "cast"):
                out = fn(ray, active)
                dr.eval(out)
            rays.seconds += t["cast"]
            return out

        setattr(virtual, name, timed_cast)

    instrument("hit_distance", "shadow")
    instrument("intersect", "closest")
    try:
        renderer.render(seed=seed, filtered=True)  # warm-up: the split kernels compile
        captured[0] = VirtualRays()
        renderer.render(seed=seed, filtered=True)
    finally:
        for name in ("hit_distance", "intersect"):
            delattr(virtual, name)  # the instance attributes hid the class's methods
    return captured[0]


def raw_ray_rates(renderer: Renderer, rays: VirtualRays, repeats: int) -> dict:
    """Mitsuba alone on the frame's own rays and masks, each batch evaluated, medians of
    ``repeats`` passes over all batches: ``raw_ray_test_per_s`` (``ray_test`` on the shadow
    rays), ``raw_ray_intersect_per_s`` (``ray_intersect_preliminary`` on the closest-hit
    rays), and ``virtual_vs_raw``: the tracer's casts' rate over Mitsuba's on the same mix."""
    scene = renderer.virtual.scene

    def seconds(batches, cast):
        def run():
            for ray, active in batches:
                dr.eval(cast(ray, active))

        return statistics.median(warm_times(run, repeats)[0]) if batches else 0.0

    t_test = seconds(rays.shadow, lambda r, a: scene.ray_test(r, active=a))
    t_hit = seconds(rays.closest, lambda r, a: scene.ray_intersect_preliminary(r, active=a))
    n = rays.shadow_rays + rays.closest_rays
    return {
        "raw_ray_test_per_s": rays.shadow_rays / t_test if t_test > 0 else None,
        "raw_ray_intersect_per_s": rays.closest_rays / t_hit if t_hit > 0 else None,
        "virtual_vs_raw": (t_test + t_hit) / rays.seconds if rays.seconds > 0 and n else None,
    }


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


def _new_capture(scene, k: int, fused=None):
    """(capture, surface) of a new capture of ``scene`` read from its files: the sequence's
    frame ``k`` (cycling through the selection) with its surface ray-cast from ``fused``
    (``sequence.fusion.FusedMap``; None: the single-frame map), else the scene file's
    capture read again."""
    if scene.sequence is None:
        return load_scene(scene.path).capture, None
    capture, surface, _ = frame_surface(scene, k % len(scene.sequence.frames), fused)
    return capture, surface


def frame_timings(renderer: Renderer, repeats: int, fused=None) -> dict:
    """Warm frame, new-capture and edit times of ``renderer`` (medians, s), its stages and
    culled fraction; the renderer's capture and placements are restored afterwards
    (``fused``: a sequence's fused map, which each new frame's surface is cast from)."""
    stage_runs: list[dict] = []
    frames: list = []

    def frame():
        frames.append(renderer.render(seed=len(frames), filtered=True))
        stage_runs.append(frames[-1].timings_s)

    frame_times, _ = warm_times(frame, repeats)
    stage_runs = stage_runs[1:]  # drop the warm-up
    out = {
        "frame_s_median": statistics.median(frame_times),
        "frame_s_all": frame_times,
        "stages_s": {
            k: statistics.median(r.get(k, 0.0) for r in stage_runs) for k in ("trace", "bounce", "filter", "composite")
        },
        "culled_fraction": float(frames[-1].culled.mean()) if frames[-1].culled is not None else 0.0,
    }
    scene = renderer.scene
    original = (scene.capture, None) if fused is None else _new_capture(scene, 0, fused)

    def new_frame():
        renderer.set_capture(*_new_capture(scene, len(frames), fused))
        frames.append(renderer.render(seed=len(frames), filtered=True))

    times, _ = warm_times(new_frame, repeats)
    renderer.set_capture(*original)
    out["new_frame_s_median"] = statistics.median(times)
    out["new_frame_source"] = "the scene file's capture files read again"
    if scene.sequence is not None:
        out["new_frame_source"] = "sequence frames in turn" + (", surfaces cast from the fused map" if fused else "")
    if renderer.virtual.empty:
        return out
    home = renderer.virtual.objects[0].placement

    def edit_then_frame():
        """An edit, then a frame of the edited scene: the pair's ratio is free of the drift
        between separate rounds."""
        step = EDIT_STEP_M * (len(frames) % 2 * 2 - 1)
        t: dict = {}
        with stage_timer(t, "edit"):
            renderer.move_object(0, replace(home, translate=(home.translate[0] + step, *home.translate[1:])))
            frames.append(renderer.render(seed=len(frames), filtered=True))
        with stage_timer(t, "frame"):
            frames.append(renderer.render(seed=len(frames), filtered=True))
        return t

    edit_then_frame()  # untimed: the moved geometry's first kernels
    pairs = [edit_then_frame() for _ in range(repeats)]
    renderer.move_object(0, Placement(home.translate, home.rotate, home.scale))
    out["edit_s_median"] = statistics.median(p["edit"] for p in pairs)
    out["edit_over_frame_paired"] = statistics.median(p["edit"] / p["frame"] for p in pairs)
    return out


def cold_setup(scene_path, geometry: GeometrySettings, repeats: int) -> float:
    """Median wall time (s) of a new scene's set-up, kernels cached: ``load_scene`` and a
    new ``Renderer`` (the first frame is ``frame_s``)."""

    def setup():
        Renderer(replace(load_scene(scene_path), geometry=geometry))

    return statistics.median(warm_times(setup, repeats)[0])


def peer_timings(renderer: Renderer, repeats: int) -> dict:
    """Warm medians (s) of Mitsuba ``path`` at 16 spp on the peer scene, and of the same
    with albedo and normal AOVs followed by OIDN (None without pyoidn, the ``compare`` extra)."""
    mts = peer_scene(renderer.scene, renderer.realmap.depth_filled_m, spp=PEER_SPP)
    seeds = iter(range(10**6))

    def path():
        dr.eval(mi.render(mts, spp=PEER_SPP, seed=next(seeds)))

    out = {"peer_path16_s": statistics.median(warm_times(path, repeats)[0])}
    try:
        import pyoidn  # noqa: F401
    except ImportError:
        out["peer_path16_oidn_s"] = None
        return out

    def path_oidn():
        oidn(*render_with_aovs(mts, PEER_SPP, next(seeds)))

    out["peer_path16_oidn_s"] = statistics.median(warm_times(path_oidn, repeats)[0])
    return out


@dataclass
class BenchSettings:
    """What the bench measures: ``modes`` (labels as ``realgeometry.parse_modes`` reads
    them, e.g. ``hybrid+planes``; the first one's figures are the
    record's top level), ``repeats`` per timing, the peer, the per-section profile; and in
    child processes: ``command_runs`` whole commands each (0: none), the 1920 x 1080 frame's
    peak memory, the scaling records."""

    repeats: int = 5
    modes: tuple = DEFAULT_MODES
    peer: bool = True
    profile: bool = False
    command_runs: int = 3
    memory: bool = True
    scaling: bool = False
    device: str = "cpu"


def run_bench(scene_path, settings: BenchSettings | None = None) -> dict:
    """The in-process part of the benchmark's JSON record for the scene file ``scene_path``
    (the module docstring); the first mode's figures at the top level, every mode's under
    ``by_mode``."""
    settings = settings or BenchSettings()
    t0 = time.perf_counter()
    base = load_scene(scene_path)
    result: dict = {"by_mode": {}}
    peer_repeats = max(1, min(settings.repeats, 3))
    fused, surface = None, None
    if base.sequence is not None and base.sequence.fusion is not None:
        fused, _ = fuse(base)
        capture, surface = _new_capture(base, 0, fused)
        base = replace(base, capture=capture)
    for i, mode in enumerate(settings.modes):
        geometry = parse_modes(mode)[0]
        renderer = Renderer(replace(base, geometry=geometry), surface=surface)
        record = {
            "real_geometry": geometry.mode,
            "extend_planes": geometry.extend_planes,
            "setup_s": renderer.setup_timings,
        }
        if renderer.real_geometry is not None and renderer.real_geometry.fused is not None:
            record["fused_mesh_triangles"] = int(renderer.real_geometry.fused.face_count())
        record.update(frame_timings(renderer, settings.repeats, fused))
        record["cold_setup_s"] = cold_setup(scene_path, geometry, peer_repeats)
        result["by_mode"][mode] = record
        if i > 0:
            continue
        if not renderer.virtual.empty:
            rays = frame_rays(renderer)  # holds the frame's rays (a few hundred MB) until the rates are taken
            n_rays = rays.shadow_rays + rays.closest_rays
            result.update(
                virtual_rays_per_frame=n_rays,
                virtual_shadow_rays_per_frame=rays.shadow_rays,
                virtual_rays_per_s=n_rays / rays.seconds if rays.seconds > 0 else None,
                **raw_ray_rates(renderer, rays, settings.repeats),
            )
            del rays
            dr.flush_malloc_cache()  # give the rays' memory back before the child processes start
        if settings.profile:
            result["profile_s"] = profile_sections(renderer, settings.repeats)
        if settings.peer:
            result.update(peer_timings(renderer, peer_repeats))
    first = result["by_mode"][settings.modes[0]]
    h, w = base.capture.shape
    head = {
        "scene": str(scene_path),
        "variant": mi.variant(),
        "resolution": [w, h],
        "samples": {"aa": base.trace.aa, "secondary": base.trace.secondary},
        "repeats": settings.repeats,
        "warm": True,
        **first,
    }
    result = {**head, **result}
    if result.get("peer_path16_s"):
        for record in result["by_mode"].values():
            record["frame_vs_peer"] = record["frame_s_median"] / result["peer_path16_s"]
        result["frame_vs_peer"] = first["frame_s_median"] / result["peer_path16_s"]
    result["bench_in_process_s"] = time.perf_counter() - t0
    return result


def full_bench(scene_path, settings: BenchSettings, progress=None) -> dict:
    """``run_bench``, then the whole-process timings (``eval.bench_process``), the 1080p
    frame's peak memory and, with ``settings.scaling``, the scaling records; with the
    machine's load average (1 minute) at the start and the end."""
    load = [os.getloadavg()[0]]
    result = run_bench(scene_path, settings)
    if settings.command_runs > 0:
        result.update(command_timings(str(scene_path), settings.command_runs, settings.device))
        if result.get("command_s") and result.get("peer_command_s"):
            result["command_vs_peer_of_medians"] = result["command_s"] / result["peer_command_s"]
    if settings.memory:
        result.update(peak_memory_1080p(str(scene_path), settings.device))
    if settings.scaling:
        result.update(scaling(str(scene_path), settings.device, progress))
    load.append(os.getloadavg()[0])
    result["machine"] = f"{os.cpu_count()} CPU cores, Dr.Jit {mi.variant()}"
    target = backend.llvm_target() if mi.variant().startswith("llvm") else None
    if target is not None:  # what the kernels were compiled for (backend.tune_llvm_target)
        result["llvm_target"] = {
            "cpu": target.cpu,
            "vector_width": target.vector_width,
            "fast_gather": target.has("+fast-gather"),
        }
    result["load_average_1min"] = {"start": load[0], "end": load[1]}
    return result
