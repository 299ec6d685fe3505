"""Batch rendering of a sequence: every selected frame of a ``[sequence]`` scene through the whole data
flow, one Ray task per frame, then an mp4.

* The real-world map is fused once in the driver (fusion.FusedMap over every selected frame
  that loads) and ray-cast at each frame's pose; the surface travels to the frame's task.
* Exposure "auto" is estimated once, on the first selected frame of the scene file, and kept
  for all frames, so the sequence does not flicker with what each frame happens to see.
* Frame ``n`` is rendered with seed ``render.seed + n``: reproducible, independent noise.
* Output ``DIR/frames/frame_NNNNNN.exr`` (linear composite) and ``.png``, written through
  a staging folder, the PNG last: a frame is finished when its PNG exists, and finished
  frames are skipped when the command runs again. A frame that fails (unreadable depth, ...)
  is reported with its cause; the others go on. ``DIR/sequence.mp4`` (H.264) holds the
  finished frames in order; ``DIR/sequence_report.json`` the per-frame status and timings;
  ``DIR/fusion.png`` what fusion changed on the first frame rendered.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np

from .. import backend
from ..errors import InputError
from ..io.atomic import atomic_file, atomic_outputs, write_json
from ..io.images import write_exr, write_png
from ..io.scene_file import load_scene
from ..render.pipeline import Renderer
from .fusion import FusedMap, plot_fusion
from .loaders import parse_frame_range

FRAMES_DIR = "frames"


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


def render_frame(scene_path: str, number: int, surface, exposure: float, out_dir: str, device: str = "cpu") -> dict:
    """Render frame ``number`` of the scene's sequence into ``out_dir/frames``; never raises:
    returns {"number", "status": "done" | "failed", "error", "time_s"}."""
    t0 = time.perf_counter()
    try:
        # Dr.Jit keeps its default thread pool: dr.set_thread_count(1) deadlocks Mitsuba 3.9.1's EXR reader.
        backend.use(device)
        scene = load_scene(scene_path)
        seq = scene.sequence
        capture = replace(seq.capture(seq.numbers.index(number)), exposure=exposure)
        frame = Renderer(replace(scene, capture=capture), surface=surface).render(seed=scene.trace.seed + number)
        name = frame_name(number)
        with atomic_outputs(os.path.join(out_dir, FRAMES_DIR)) as stage:  # moved in name order: .exr, then .png
            write_exr(os.path.join(stage, name + ".exr"), {"": frame.composite})
            write_png(os.path.join(stage, name + ".png"), frame.composite)
        return {
            "number": number,
            "status": "done",
            "error": None,
            "time_s": time.perf_counter() - t0,
            "timings_s": frame.timings_s,
        }
    except Exception as exc:  # reported per frame; the sequence goes on
        return {
            "number": number,
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "time_s": time.perf_counter() - t0,
        }


def write_video(png_paths: list[str], path: str, fps: float) -> None:
    """H.264 mp4 of the PNGs in order, written under a temporary name, then renamed."""
    import imageio.v2 as imageio

    with (
        atomic_file(path) as tmp,
        imageio.get_writer(
            tmp, fps=fps, codec="libx264", quality=8, macro_block_size=16, ffmpeg_log_level="error"
        ) as writer,
    ):
        for p in png_paths:
            writer.append_data(imageio.imread(p))


def _ray_runner(address: str | None, workers: int):
    """A function submitting ``render_frame`` as Ray tasks, and one to collect finished ones."""
    import ray

    if not ray.is_initialized():
        if address:
            ray.init(address=address, logging_level="ERROR")
        else:
            ray.init(num_cpus=workers, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    task = ray.remote(num_cpus=1)(render_frame)

    def submit(*args):
        return task.remote(*args)

    def wait(pending: list):
        done, rest = ray.wait(pending, num_returns=1)
        return [ray.get(d) for d in done], rest

    return submit, wait


def render_sequence(
    scene_path: str,
    out_dir: str,
    frames: str | None = None,
    *,
    workers: int = 2,
    ray_address: str | None = None,
    device: str = "cpu",
    fps: float = 15.0,
    progress: bool = True,
) -> dict:
    """Render the selected frames (``"A:B"`` over the scene's own selection; None: all), with
    ``workers`` local Ray workers, an existing cluster at ``ray_address``, or in this
    process when ``workers == 0``. Returns (and writes) the sequence report."""
    from tqdm import tqdm

    backend.use(device)
    scene = load_scene(scene_path)
    if scene.sequence is None:
        raise InputError(scene_path, "sequence", "render-seq needs a [sequence] table")
    seq = scene.sequence
    chosen = [seq.numbers[i] for i in parse_frame_range(frames or ":", len(seq.numbers), scene_path, "--frames")]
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
    t_setup = time.perf_counter() - t_start

    submit, wait = _ray_runner(ray_address, workers) if workers > 0 and todo else (None, None)
    stats: dict[int, dict] = {}
    bar = tqdm(
        total=len(chosen),
        initial=len(chosen) - len(todo) - len(results),
        desc="frames",
        unit="frame",
        disable=not progress or None,
    )
    bar.update(len(results))
    pending = []
    for n in todo:
        i = seq.numbers.index(n)
        try:
            _, surface, stats[n] = frame_surface(scene, i, fused)
            if fused is not None and len(stats) == 1:  # what fusion did, as a picture
                with atomic_outputs(out_dir) as stage:
                    plot_fusion(*fused.last, os.path.join(stage, "fusion.png"))
        except InputError as exc:
            results[n] = {"number": n, "status": "failed", "error": str(exc), "time_s": 0.0}
            bar.update(1)
            continue
        args = (os.path.abspath(scene_path), n, surface, exposure, os.path.abspath(out_dir), device)
        if submit is None:
            results[n] = render_frame(*args)
            bar.update(1)
        else:
            pending.append(submit(*args))
    while pending:
        done, pending = wait(pending)
        for r in done:
            results[r["number"]] = r
            bar.update(1)
    bar.close()

    for n in chosen:
        if n not in results:
            results[n] = {"number": n, "status": "skipped (finished before)", "error": None, "time_s": 0.0}
        results[n]["fusion"] = stats.get(n)
        results[n]["timestamp"] = seq.frames[seq.numbers.index(n)].timestamp
    done_pngs = [os.path.join(frames_dir, frame_name(n) + ".png") for n in chosen if finished(n)]
    video = os.path.join(out_dir, "sequence.mp4")
    if done_pngs:
        write_video(done_pngs, video, fps)
    rendered = [r["time_s"] for r in results.values() if r["status"] == "done"]
    report = {
        "scene": os.path.abspath(scene_path),
        "frames": chosen,
        "device": device,
        "runner": "in-process"
        if workers == 0
        else (f"ray {ray_address}" if ray_address else f"ray local, {workers} workers"),
        "exposure": exposure,
        "fusion": None if seq.fusion is None else vars(seq.fusion),
        "setup_s": t_setup,
        "wall_s": time.perf_counter() - t_start,
        "frame_s_median": float(np.median(rendered)) if rendered else None,
        "failed": [n for n in chosen if results[n]["status"] == "failed"],
        "video": video if done_pngs else None,
        "per_frame": [results[n] for n in chosen],
    }
    write_json(os.path.join(out_dir, "sequence_report.json"), report)
    return report
