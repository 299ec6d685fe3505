"""Batch rendering of a sequence: every selected frame of a ``[sequence]`` scene through the whole data
flow, in chunks of frames (one Ray task and one Renderer per chunk), then an mp4.

* The real-world map is fused once in the driver (fusion.FusedMap over every selected frame
  that loads) and ray-cast at each frame's pose; the surfaces travel to the chunk's task.
* Exposure "auto" is estimated once, on the first selected frame of the scene file, and kept
  for all frames, so the sequence does not flicker with what each frame happens to see.
* Frame ``n`` is rendered with seed ``render.seed + n``, its objects at their keyframed
  placement of frame ``n`` (``virtual.placement_at``).
* Temporal reuse (``render.temporal``, on by default): the frames are cut into chunks of
  ``chunk`` on a fixed grid of positions in the scene's selection, and each chunk's history
  starts ``warmup`` frames before it (those re-rendered, not written). A frame's result
  therefore depends only on its chunk's frames, not on the worker count, the ``--frames``
  range or resuming. A frame that fails (or does not load) restarts the history after it.
* Frames come back to the driver, which writes them (no shared filesystem needed):
  ``DIR/frames/frame_NNNNNN.exr`` (linear composite) and ``.png`` through a staging folder,
  the PNG last: a frame is finished when its PNG exists, and finished frames are skipped
  when the command runs again (their chunk's earlier frames re-rendered as history).
* Faults: a frame that raises, a worker that dies (a chunk whose worker dies is run again
  once from its start; dying twice on one frame fails that frame, and the chunk goes on
  after it), a write that fails (disk full) each fail their frames with the cause in the
  report; the others go on. ``DIR/sequence.mp4`` (H.264) holds the finished frames in order;
  ``DIR/sequence_report.json`` the per-frame status, cause and timings; ``DIR/fusion.png``
  what fusion changed on the first frame rendered.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from .. import backend
from ..errors import InputError
from ..io.atomic import atomic_file, atomic_outputs, write_json
from ..io.images import write_exr, write_png
from ..io.scene_file import load_scene
from ..render.pipeline import Renderer
from ..render.temporal import TemporalAccumulator
from ..render.virtual import placement_at
from .fusion import FusedMap, plot_fusion
from .loaders import parse_frame_range

FRAMES_DIR = "frames"
ATTEMPTS = 2  # runs of a chunk from the frame its worker died on


@dataclass
class SequenceOptions:
    """How ``render_sequence`` runs: ``frames`` ("A:B" over the scene's selection; None: all),
    ``workers`` local Ray workers (0: in this process) or a cluster at ``ray_address``,
    ``temporal`` reuse with chunks of ``chunk`` frames and ``warmup`` frames of history
    before each; ``before_frame``: called in the worker with each frame number before it is
    rendered (progress hooks, fault injection in tests)."""

    frames: str | None = None
    workers: int = 2
    ray_address: str | None = None
    device: str = "cpu"
    fps: float = 15.0
    progress: bool = True
    temporal: bool = True
    chunk: int = 8
    warmup: int = 4
    before_frame: Callable[[int], None] | None = None


@dataclass
class ChunkFrame:
    number: int  # the frame's index in the whole sequence
    surface: object  # the fused surface at its pose, or None (single-frame map)
    emit: bool  # rendered for the output (else history only)


@dataclass
class ChunkJob:
    """One task's frames, in order, and what every frame needs besides its own data."""

    scene_path: str
    frames: list[ChunkFrame]
    exposure: float
    device: str = "cpu"
    temporal: bool = True
    before_frame: Callable[[int], None] | None = None
    attempt: int = 1
    history_from: list[int] = field(default_factory=list)  # frames whose history restarted (after a failure)


def frame_name(number: int) -> str:
    return f"frame_{number:06d}"


def fuse(scene) -> tuple[object | None, dict[int, str]]:
    """(FusedMap of the frames that load, or None without fusion; {frame number: error})."""
    seq = scene.sequence
    failures: dict[int, str] = {}
    if seq.fusion is None:
        return None, failures
    fused = FusedMap(seq.fusion)
    for i, number in enumerate(seq.numbers):
        try:
            fused.integrate(seq.capture(i))
        except InputError as exc:
            failures[number] = str(exc)
    return fused, failures


def frame_surface(scene, i: int, fused):
    """(capture, surface or None for the single-frame map, fusion stats) of selected frame i."""
    capture = scene.sequence.capture(i)
    if fused is None:
        return capture, None, {}
    surface, stats = fused.surface(capture)
    return capture, surface, stats


def sequence_exposure(scene, fused) -> float:
    """The scene's exposure, or the grey-world estimate on its first selected frame."""
    if scene.sequence.exposure is not None:
        return scene.sequence.exposure
    capture, surface, _ = frame_surface(scene, 0, fused)
    return Renderer(replace(scene, capture=capture), surface=surface).exposure


def render_chunk(job: ChunkJob):
    """Render the chunk's frames in order with one Renderer (and one temporal history);
    yields, per frame, {"number", "status": "started"} before it and, for the emitted ones,
    {"number", "status": "done" | "failed", "error", "time_s", "timings_s", "image"} after;
    never raises for a frame (a frame that fails restarts the history)."""
    backend.use(job.device)
    # Dr.Jit keeps its default thread pool: dr.set_thread_count(1) deadlocks Mitsuba 3.9.1's EXR reader.
    scene = load_scene(job.scene_path)
    seq = scene.sequence
    renderer = None
    history = TemporalAccumulator() if job.temporal else None
    for item in job.frames:
        yield {"number": item.number, "status": "started"}
        t0 = time.perf_counter()
        try:
            if job.before_frame is not None:
                job.before_frame(item.number)
            capture = replace(seq.capture(seq.numbers.index(item.number)), exposure=job.exposure)
            if renderer is None:
                renderer = Renderer(replace(scene, capture=capture), surface=item.surface)
            else:
                renderer.set_capture(capture, item.surface)
            for i, obj in enumerate(scene.objects):
                if obj.keyframes:
                    renderer.move_object(i, placement_at(obj, item.number))
            frame = renderer.render(seed=scene.trace.seed + item.number, filtered=item.emit, history=history)
            result = {"status": "done", "error": None, "timings_s": frame.timings_s, "image": frame.composite}
        except Exception as exc:  # reported per frame; the chunk goes on with a fresh history
            result = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
            if history is not None:
                history.reset()
        if item.emit:
            yield {"number": item.number, "time_s": time.perf_counter() - t0, **result}


def write_frame(out_dir: str, number: int, image: np.ndarray) -> None:
    """The frame's .exr and .png into ``out_dir/frames``, whole or not at all."""
    folder = os.path.join(out_dir, FRAMES_DIR)
    name = frame_name(number)
    try:
        with atomic_outputs(folder) as stage:  # moved in name order: .exr, then .png
            write_exr(os.path.join(stage, name + ".exr"), {"": image})
            write_png(os.path.join(stage, name + ".png"), image)
    except BaseException:
        if not os.path.isfile(os.path.join(folder, name + ".png")):  # an .exr moved before the failure
            for ext in (".exr", ".png"):
                if os.path.isfile(os.path.join(folder, name + ext)):
                    os.remove(os.path.join(folder, name + ext))
        raise


def write_video(images: Iterable[np.ndarray], path: str, fps: float) -> None:
    """H.264 mp4 of 8-bit RGB images in order, written under a temporary name, then renamed."""
    import imageio.v2 as imageio

    with (
        atomic_file(path) as tmp,
        imageio.get_writer(
            tmp, fps=fps, codec="libx264", quality=8, macro_block_size=16, ffmpeg_log_level="error"
        ) as writer,
    ):
        for image in images:
            writer.append_data(image)


def chunk_jobs(scene, scene_path: str, todo: list[int], surfaces: dict, exposure: float, opts: SequenceOptions):
    """The chunks covering the frames ``todo``: per chunk of the fixed grid over the scene's
    selection, from ``warmup`` frames before it (temporal; the frames that loaded) to its
    last frame to do."""
    seq = scene.sequence
    pos = {n: i for i, n in enumerate(seq.numbers)}
    size = opts.chunk if opts.temporal else 1
    warmup = opts.warmup if opts.temporal else 0
    wanted = set(todo)
    jobs = []
    for c in sorted({pos[n] // size for n in todo}):
        last = max(pos[n] for n in todo if pos[n] // size == c)
        span = seq.numbers[max(c * size - warmup, 0) : last + 1] if opts.temporal else [seq.numbers[last]]
        frames = [ChunkFrame(n, surfaces[n], n in wanted and pos[n] // size == c) for n in span if n in surfaces]
        jobs.append(
            ChunkJob(os.path.abspath(scene_path), frames, exposure, opts.device, opts.temporal, opts.before_frame)
        )
    return jobs


def _crash_retry(job: ChunkJob, started: int | None, returned: set, error: str) -> tuple[ChunkJob | None, dict | None]:
    """After the worker running ``job`` died on frame ``started`` (``returned``: the frames
    that came back before): (the job to run next or None, the failed frame's result or
    None). While attempts remain, the same job from its start (the returned frames as
    history only); then the frame fails and the job goes on after it, history restarted."""
    frames = [replace(f, emit=f.emit and f.number not in returned) for f in job.frames]
    if job.attempt < ATTEMPTS:
        retry = replace(job, frames=frames, attempt=job.attempt + 1)
        return (retry if any(f.emit for f in frames) else None), None
    cut = next((i for i, f in enumerate(frames) if f.number == started), 0)
    failed = None
    if frames[cut].emit:
        failed = {
            "number": frames[cut].number,
            "status": "failed",
            "error": f"worker died {job.attempt} times on this frame: {error}",
            "time_s": 0.0,
        }
    rest = frames[cut + 1 :]
    if not any(f.emit for f in rest):
        return None, failed
    return replace(job, frames=rest, attempt=1, history_from=[*job.history_from, rest[0].number]), failed


def _run_local(jobs: list[ChunkJob], on_result) -> None:
    for job in jobs:
        for r in render_chunk(job):
            if r["status"] != "started":
                on_result(r, job)


def _run_ray(jobs: list[ChunkJob], address: str | None, workers: int, on_result) -> None:
    """The chunks as Ray generator tasks, results handed to ``on_result`` as they arrive; a
    dead worker's chunk is run again (``_crash_retry``)."""
    import ray

    if not ray.is_initialized():
        if address:
            ray.init(address=address, logging_level="ERROR")
        else:
            ray.init(num_cpus=workers, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=0)(render_chunk)
    pending = {task.remote(job): (job, {"started": None, "returned": set()}) for job in jobs}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        gen = ready[0]
        job, state = pending[gen]
        try:
            r = ray.get(next(gen))
        except StopIteration:
            del pending[gen]
            continue
        except Exception as exc:  # the worker died (or the task could not run)
            del pending[gen]
            cause = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            retry, failed = _crash_retry(job, state["started"], state["returned"], cause)
            if failed is not None:
                on_result(failed, job)
            if retry is not None:
                pending[task.remote(retry)] = (retry, {"started": None, "returned": set()})
            continue
        if r["status"] == "started":
            state["started"] = r["number"]
        else:
            state["returned"].add(r["number"])
            on_result(r, job)


def render_sequence(scene_path: str, out_dir: str, options: SequenceOptions | None = None) -> dict:
    """Render the selected frames (``SequenceOptions``) into ``out_dir``. Returns (and writes)
    the sequence report; ``failed`` lists the frames that did not finish."""
    from tqdm import tqdm

    opts = options or SequenceOptions()
    backend.use(opts.device)
    scene = load_scene(scene_path)
    if scene.sequence is None:
        raise InputError(scene_path, "sequence", "render-seq needs a [sequence] table")
    if opts.chunk < 1 or opts.warmup < 0:
        raise InputError(scene_path, "--chunk", f"need chunk >= 1 and warmup >= 0, got {opts.chunk}, {opts.warmup}")
    seq = scene.sequence
    chosen = [seq.numbers[i] for i in parse_frame_range(opts.frames or ":", len(seq.numbers), scene_path, "--frames")]
    frames_dir = os.path.join(out_dir, FRAMES_DIR)
    os.makedirs(frames_dir, exist_ok=True)
    finished = lambda n: os.path.isfile(os.path.join(frames_dir, frame_name(n) + ".png"))  # noqa: E731
    todo = [n for n in chosen if not finished(n)]

    t_start = time.perf_counter()
    fused, failures = fuse(scene) if todo else (None, {})
    results = {
        n: {"number": n, "status": "failed", "error": e, "time_s": 0.0} for n, e in failures.items() if n in todo
    }
    todo = [n for n in todo if n not in results]
    exposure = sequence_exposure(scene, fused) if todo else None
    # Surfaces of the frames to do and of the history before them in their chunks.
    jobs_all = chunk_jobs(scene, scene_path, todo, {n: None for n in seq.numbers if n not in failures}, exposure, opts)
    stats: dict[int, dict] = {}
    surfaces: dict[int, object] = {}
    for job in jobs_all:
        for f in job.frames:
            if f.number in surfaces or f.number in results:
                continue
            try:
                _, surfaces[f.number], stats[f.number] = frame_surface(scene, seq.numbers.index(f.number), fused)
                if fused is not None and len(stats) == 1:  # what fusion did, as a picture
                    with atomic_outputs(out_dir) as stage:
                        plot_fusion(*fused.last, os.path.join(stage, "fusion.png"))
            except InputError as exc:
                if f.number in todo:
                    results[f.number] = {"number": f.number, "status": "failed", "error": str(exc), "time_s": 0.0}
    todo = [n for n in todo if n not in results]
    jobs = chunk_jobs(scene, scene_path, todo, surfaces, exposure, opts)
    t_setup = time.perf_counter() - t_start

    bar = tqdm(
        total=len(chosen),
        initial=len(chosen) - len(todo),
        desc="frames",
        unit="frame",
        disable=not opts.progress or None,
    )

    def on_result(r: dict, job: ChunkJob) -> None:
        image = r.pop("image", None)
        if r["status"] == "done":
            try:
                write_frame(out_dir, r["number"], image)
            except OSError as exc:  # disk full, permissions: the frame is not finished
                r.update(status="failed", error=f"writing the frame: {type(exc).__name__}: {exc}")
        r["history_from"] = next((h for h in reversed(job.history_from) if h <= r["number"]), None)
        results[r["number"]] = r
        bar.update(1)

    if jobs and opts.workers > 0:
        _run_ray(jobs, opts.ray_address, opts.workers, on_result)
    else:
        _run_local(jobs, on_result)
    bar.close()
    return _report(scene, scene_path, out_dir, chosen, results, stats, exposure, opts, t_start, t_setup)


def _report(scene, scene_path, out_dir, chosen, results, stats, exposure, opts, t_start, t_setup) -> dict:
    """The video of the finished frames and sequence_report.json."""
    import imageio.v2 as imageio

    seq = scene.sequence
    frames_dir = os.path.join(out_dir, FRAMES_DIR)
    for n in chosen:
        if n not in results:
            results[n] = {"number": n, "status": "skipped (finished before)", "error": None, "time_s": 0.0}
        results[n]["fusion"] = stats.get(n)
        results[n]["timestamp"] = seq.frames[seq.numbers.index(n)].timestamp
    done_pngs = [os.path.join(frames_dir, frame_name(n) + ".png") for n in chosen if results[n]["status"] != "failed"]
    video, video_error = os.path.join(out_dir, "sequence.mp4"), None
    if done_pngs:
        try:
            write_video((imageio.imread(p) for p in done_pngs), video, opts.fps)
        except OSError as exc:
            video_error = f"{type(exc).__name__}: {exc}"
    rendered = [r["time_s"] for r in results.values() if r["status"] == "done"]
    runner = "in-process" if opts.workers == 0 else f"ray {opts.ray_address}" if opts.ray_address else None
    report = {
        "scene": os.path.abspath(scene_path),
        "frames": chosen,
        "device": opts.device,
        "runner": runner or f"ray local, {opts.workers} workers",
        "temporal": {"enabled": opts.temporal, "chunk": opts.chunk, "warmup": opts.warmup} if opts.temporal else None,
        "exposure": exposure,
        "fusion": None if seq.fusion is None else vars(seq.fusion),
        "setup_s": t_setup,
        "wall_s": time.perf_counter() - t_start,
        "frame_s_median": float(np.median(rendered)) if rendered else None,
        "failed": [n for n in chosen if results[n]["status"] == "failed"],
        "video": video if done_pngs and video_error is None else None,
        "video_error": video_error,
        "per_frame": [results[n] for n in chosen],
    }
    write_json(os.path.join(out_dir, "sequence_report.json"), report)
    return report
