"""The ``mixray`` command line."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import typer

from .io.atomic import write_json

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Physically based mixed-reality rendering of RGB-D captures with virtual objects.",
)

# Set by ``main`` (the console script), not by an in-process caller such as a test's runner.
_END_PROCESS_WHEN_DONE = False

DEVICE_HELP = "Compute backend: 'cpu' (Dr.Jit LLVM, Embree) or 'cuda' (Dr.Jit CUDA, OptiX)."


def _fail(message: str, code: int = 2):
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def run_scene(scene_path: Path, out: Path, seed: int | None, filtered: bool, device: str, outputs: str = "all") -> dict:
    """Load, render and write one scene with a progress bar, writing the files ``outputs``
    names (``render.outputs.parse_outputs``); returns the report."""
    from tqdm import tqdm

    from . import backend
    from .errors import InputError

    try:
        backend.use(device)
    except backend.BackendError as exc:
        _fail(str(exc))
    from .io.scene_file import load_scene
    from .render.outputs import parse_outputs, write_frame
    from .render.pipeline import Renderer

    try:
        names = parse_outputs(outputs)
    except ValueError as exc:
        _fail(f"--outputs: {exc}")

    steps = ["load scene", "set up map, environment, meshes", "trace, filter, composite", "write outputs"]
    bar = tqdm(total=len(steps), desc=steps[0], unit="stage", file=sys.stderr, disable=None)
    try:
        t0 = time.perf_counter()
        scene = load_scene(scene_path)
        t_load = time.perf_counter() - t0
        bar.update(1)
        bar.set_description(steps[1])
        surface = None
        if scene.sequence is not None and scene.sequence.fusion is not None:
            from .sequence.batch import frame_surface, fuse

            _, surface, _ = frame_surface(scene, 0, fuse(scene)[0])  # the sequence's first frame, fused
        renderer = Renderer(scene, surface=surface)
        bar.update(1)
        bar.set_description(steps[2])
        frame = renderer.render(seed=seed, filtered=filtered)
        bar.update(1)
        bar.set_description(steps[3])
        report = {
            "scene": str(scene_path),
            "device": device,
            "variant": backend.VARIANTS[device],
            "resolution": list(frame.composite.shape[1::-1]),
            "seed": frame.settings["seed"],
            "settings": frame.settings,
            "timings_s": {"load_scene": t_load, **frame.timings_s},
        }
        t0 = time.perf_counter()
        write_frame(frame, str(out), report, names)
        bar.update(1)
    except InputError as exc:
        bar.close()
        _fail(str(exc))
    bar.close()
    typer.echo(
        f"wrote {out}/composite.png ({report['resolution'][0]}x{report['resolution'][1]}, "
        f"trace {frame.timings_s['trace']:.2f} s, write {time.perf_counter() - t0:.2f} s)"
    )
    return report


@app.command()
def render(
    scene: Path = typer.Argument(..., help="Scene file (TOML)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
    seed: int | None = typer.Option(None, help="Random seed (default: the scene's render.seed)."),
    no_filter: bool = typer.Option(False, "--no-filter", help="Skip the denoising filter stage."),
    device: str = typer.Option("cpu", help=DEVICE_HELP),
    outputs: str = typer.Option(
        "default",
        help="Comma-separated files to write: composite.png, composite.exr, layers.exr, report.json (these four "
        "are 'default'), buffers.exr, filter.exr, filter_sigma.png (the filter's, only when filtered), or 'all'.",
    ),
):
    """Render a scene file to composite.png/.exr, layers.exr and report.json (--outputs: more or fewer).

    Example: mixray render examples/groundtruth/desk/scene.toml --out out/gt_desk --seed 1 --outputs all
    """
    run_scene(scene, out, seed, not no_filter, device, outputs)
    if _END_PROCESS_WHEN_DONE:
        # The outputs are on disk: end without tearing down Dr.Jit's and Mitsuba's memory
        # (a gigabyte at 640 x 480), which a user would wait for to no end.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


@app.command("render-seq")
def render_seq(
    scene: Path = typer.Argument(..., help="Scene file (TOML) with a [sequence] table."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (frames/, sequence.mp4, sequence_report.json)."),
    frames: str | None = typer.Option(None, help="'A:B' (B exclusive) within the scene's frames; default all."),
    workers: int = typer.Option(
        2, min=0, help="Local Ray workers, one chunk of frames each at a time; 0 renders in this process."
    ),
    ray_address: str | None = typer.Option(None, help="Address of an existing Ray cluster (e.g. ray://host:10001)."),
    fps: float = typer.Option(
        15.0, min=0.1, help="Frame rate of sequence.mp4 (the bundled frames are every 2nd of 30 Hz)."
    ),
    device: str = typer.Option("cpu", help=DEVICE_HELP),
    temporal: bool = typer.Option(True, help="Temporal reuse of the buffers across frames (render.temporal)."),
    chunk: int = typer.Option(8, min=1, help="Frames per Ray task (one renderer and history each)."),
    warmup: int = typer.Option(4, min=0, help="Frames re-rendered as history before each chunk (not written)."),
):
    """Render a sequence in chunks of frames (one Ray task each), fused real-world map, into frames and an mp4.

    Finished frames are skipped when run again; a frame that fails (an error, a worker that
    dies, a write that fails) is reported with its cause in sequence_report.json and the
    others go on (exit code 1 if any failed).

    Example: mixray render-seq examples/tum_fr1_360/scene.toml --frames 0:5 --out out/fr1_360 --workers 2
    """
    from . import backend
    from .errors import InputError
    from .sequence.batch import SequenceOptions, render_sequence

    try:
        report = render_sequence(
            str(scene),
            str(out),
            SequenceOptions(frames, workers, ray_address, device, fps, True, temporal, chunk, warmup),
        )
    except (backend.BackendError, InputError) as exc:
        _fail(str(exc))
    for r in report["per_frame"]:
        if r["status"] == "failed":
            typer.secho(f"frame {r['number']} failed: {r['error']}", fg=typer.colors.RED, err=True)
    typer.echo(
        f"{len(report['frames']) - len(report['failed'])}/{len(report['frames'])} frames in {out}/frames, "
        f"video {report['video']}, wall {report['wall_s']:.1f} s"
    )
    if report["video_error"]:
        typer.secho(f"video not written: {report['video_error']}", fg=typer.colors.RED, err=True)
    if report["failed"] or report["video_error"]:
        raise typer.Exit(1)


@app.command()
def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="Output folder."),
    device: str = typer.Option("cpu", help=DEVICE_HELP),
):
    """Render the bundled demo: Spot on the TUM freiburg2 desk under a CC0 HDR.

    Example: mixray demo --out out/demo
    """
    from .io.bundled import demo_scene_path

    run_scene(demo_scene_path(), out, None, True, device)


@app.command()
def bench(
    json_path: Path = typer.Option(Path("out/bench.json"), "--json", help="Where to write the JSON results."),
    scene: Path | None = typer.Option(None, help="Scene file (default: the demo scene)."),
    repeats: int = typer.Option(5, min=1, help="Warm runs per timing (the median is reported)."),
    device: str = typer.Option("cpu", help=DEVICE_HELP),
    peer: bool = typer.Option(True, help="Also time Mitsuba's path integrator (and OIDN) on a mesh of the depth map."),
    profile: bool = typer.Option(
        False,
        "--profile",
        help="Also time each section of the tracer and the filter "
        "(synchronised: a profiled frame is slower than an unprofiled one).",
    ),
    modes: str = typer.Option(
        "hybrid+planes,screen,hybrid",
        help="Real-geometry modes to time (the first is the JSON's top level): screen, mesh, hybrid, each optionally "
        "+planes.",
    ),
    command_runs: int = typer.Option(
        3, min=0, help="Whole 'mixray render' and peer-script processes to time, each (0: none)."
    ),
    memory: bool = typer.Option(True, help="Also measure the peak memory of a 1920x1080 frame (a child process)."),
    scaling: bool = typer.Option(
        False, "--scaling", help="Also time 320x240 to 1920x1080 and 1k to 1M triangles (child processes, minutes)."
    ),
    scaling_plot: Path | None = typer.Option(
        None, help="PNG of the scaling records (default: bench_scaling.png beside --json)."
    ),
    viewer: bool = typer.Option(
        False,
        "--viewer",
        help="Time the interactive session instead: edit -> preview (server, browser), edit -> full frame, "
        "playback of --sequence, memory over --memory-s seconds of scripted edits (docs/view.md).",
    ),
    sequence: Path | None = typer.Option(None, help="With --viewer: a [sequence] scene to time playback on."),
    memory_s: float = typer.Option(
        600.0, min=1.0, help="With --viewer: seconds of scripted edits for the memory check."
    ),
):
    """Time what a user waits for: a frame, a new capture, an edit, a new scene, the whole command, against a peer.

    Example: mixray bench --json out/bench.json --repeats 5 --profile --scaling
    (or: mixray bench --viewer --json out/viewer.json --sequence examples/tum_fr1_360/scene.toml)
    """
    from tqdm import tqdm

    from . import backend
    from .errors import InputError
    from .eval.bench import BenchSettings, full_bench
    from .eval.bench_scaling import plot_scaling
    from .io.bundled import demo_scene_path
    from .render.realgeometry import parse_modes

    if viewer:
        from .view.bench import viewer_bench

        backend.use(device)
        result = viewer_bench(str(scene or demo_scene_path()), sequence and str(sequence), memory_s=memory_s)
        write_json(json_path, result)
        typer.echo(json.dumps(result, indent=2, default=float))
        return

    mode_list = tuple(m.strip() for m in modes.split(",") if m.strip())
    try:
        parse_modes(modes)
    except ValueError as exc:
        _fail(f"--modes: {exc}")
    settings = BenchSettings(repeats, mode_list, peer, profile, command_runs, memory, scaling, device)
    try:
        backend.use(device)
        result = full_bench(scene or demo_scene_path(), settings, lambda it: tqdm(it, desc="scaling", file=sys.stderr))
    except (backend.BackendError, InputError) as exc:
        _fail(str(exc))
    result["device"] = device
    if scaling:
        result["scaling_plot"] = plot_scaling(result, str(scaling_plot or json_path.parent / "bench_scaling.png"))
    write_json(json_path, result)
    typer.echo(json.dumps({k: v for k, v in result.items() if k not in ("scaling", "by_mode")}, indent=2))


EVAL_SCENES = {"desk": "scene.toml", "sun": "scene_sun.toml", "glossy": "scene_glossy.toml"}


@app.command()
def view(
    scene: Path = typer.Argument(..., help="Scene file (TOML)."),
    port: int = typer.Option(8000, help="Port to serve on."),
    host: str = typer.Option("127.0.0.1", help="Address to bind (not loopback: warns, the session is reachable)."),
    no_browser: bool = typer.Option(False, "--no-browser", help="Do not open a browser."),
    out: Path = typer.Option(Path("out/view"), "--out", "-o", help="Folder that Export writes the frame's outputs to."),
    device: str = typer.Option("cpu", help=DEVICE_HELP),
):
    """Interactive session in the browser: place, move and edit objects, play sequences, save the scene.

    Prints the URL with the session's token (docs/view.md). Example: mixray view src/mixray/data/desk/scene.toml
    """
    from . import backend
    from .errors import InputError

    try:
        backend.use(device)
        from .view.serve import serve

        serve(str(scene), host, port, not no_browser, str(out))
    except (InputError, backend.BackendError) as exc:
        _fail(str(exc))


@app.command("eval")
def eval_truth(
    json_path: Path = typer.Option(Path("out/eval.json"), "--json", help="Where to write the JSON results."),
    report: Path = typer.Option(Path("out/eval"), "--report", help="Folder for report.md and its PNGs."),
    scenes: str = typer.Option("desk,outdoor,curved", help="Comma-separated ground-truth scenes."),
    repeats: int = typer.Option(3, min=1, help="Warm repeats per timing (the median is reported)."),
    max_spp: int = typer.Option(1024, min=1, help="Largest spp of the path-tracing convergence curve."),
    real_geometry: str = typer.Option(
        "screen,hybrid+planes",
        "--real-geometry",
        help="Comma-separated real-geometry modes to compare: screen, mesh, hybrid, each optionally +planes; "
        "the first is the record's main mode.",
    ),
    data: Path = typer.Option(
        Path("examples/groundtruth"),
        "--data",
        help="Folder of the ground-truth scenes (examples/groundtruth in the repository).",
    ),
    same_input: bool = typer.Option(
        True,
        "--same-input/--no-same-input",
        help="Also run the same-input peer (Debevec differential rendering with Mitsuba on what mixray knows; "
        "about a minute a scene and peer).",
    ),
    probe: bool = typer.Option(
        True,
        "--probe/--no-probe",
        help="Also run the probe protocol: mixray and the same-input peer lit by the map path traced at the "
        "objects' centre (examples/groundtruth/NAME/probe.exr), the truth unchanged.",
    ),
):
    """Compare mixray with Mitsuba path tracing (and OIDN) against path-traced ground truth.

    The scenes and their cached ground truth live in the repository's examples/groundtruth
    (regenerate with python examples/groundtruth/build.py).

    Example: mixray eval --data examples/groundtruth --json out/eval.json --report out/eval
    """
    from tqdm import tqdm

    from . import backend
    from .errors import InputError
    from .eval.accuracy import evaluate, plot_scene, scene_folder, write_report
    from .eval.groundtruth import SCENES
    from .render.realgeometry import parse_modes

    backend.use("cpu")
    names = [n.strip() for n in scenes.split(",") if n.strip()]
    unknown = [n for n in names if n not in SCENES]
    if unknown:
        _fail(f"--scenes: unknown scene {unknown[0]!r}; known: {sorted(SCENES)}")
    try:
        folders = {n: scene_folder(str(data), n) for n in names}
    except InputError as exc:
        _fail(str(exc))
    try:
        modes = parse_modes(real_geometry)
    except ValueError as exc:
        _fail(f"--real-geometry: {exc}")
    report.mkdir(parents=True, exist_ok=True)
    results = {}
    bar = tqdm(names, desc="scenes", unit="scene", file=sys.stderr, disable=None)
    for name in bar:
        results[name] = evaluate(name, folders[name], repeats, max_spp, bar.set_description, modes, same_input, probe)
        plot_scene(name, results[name], str(report))
    machine = f"{os.cpu_count()} CPU cores, Dr.Jit {backend.VARIANTS['cpu']}"
    write_report(results, str(report), machine)
    out = {
        "machine": machine,
        # One record per scene, protocol (the distant environment map, or the probe) and real-geometry mode.
        "results": [
            {"scene": n, "protocol": protocol, **m}
            for n, r in results.items()
            for protocol, key in (("distant", "by_mode"), ("probe", "by_mode_probe"))
            for m in r[key].values()
        ],
        "scenes": {n: {k: v for k, v in r.items() if k != "images"} for n, r in results.items()},
    }
    write_json(json_path, out)
    typer.echo(
        json.dumps(
            {
                n: {
                    "equal_quality_speedup": r["equal_quality_speedup"],
                    "rmse_filtered16": r["methods"]["mixray_filtered16"]["rmse"],
                    "method_error_rmse": r["method_error_rmse"],
                }
                for n, r in results.items()
            },
            indent=2,
        )
    )


@app.command("eval-seq")
def eval_seq(
    json_path: Path = typer.Option(Path("out/eval_seq.json"), "--json", help="Where to write the JSON results."),
    video: str = typer.Option(
        "out/eval_seq.mp4", help="Side-by-side mp4 (spatial | temporal | OIDN | reference); '' for none."
    ),
    data: Path = typer.Option(
        Path("examples/eval_seq"), "--data", help="Folder of the eval-seq cache (examples/eval_seq in the repository)."
    ),
    plots: Path | None = typer.Option(None, help="Folder for eval_seq_curves.png and eval_seq_jump.png."),
):
    """Flicker and accuracy of sequences: per-frame filtering, temporal reuse and OIDN against a
    converged mixray sequence and path-traced truth (synthetic sequence; fr1_360).

    The cache lives in the repository's examples/eval_seq (python scripts/build_eval_seq.py).

    Example: mixray eval-seq --json docs/eval_seq.json --video out/eval_seq.mp4 --plots docs
    """
    from . import backend
    from .errors import InputError
    from .eval.sequence_eval import evaluate

    backend.use("cpu")
    try:
        result = evaluate(str(data), video or None, typer.echo, str(plots) if plots else None)
    except InputError as exc:
        _fail(str(exc))
    write_json(str(json_path), result)
    for name in ("synthetic", "fr1_360"):
        for m, rec in result[name].items():
            typer.echo(f"{name} {m}: rmse {rec['rmse']:.4g}, temporal error {rec['temporal_error']:.4g}")
    typer.echo(f"temporal stage {result['temporal_stage_s'] * 1e3:.0f} ms of {result['frame_s_median']:.2f} s a frame")


@app.command("eval-filter")
def eval_filter(
    json_path: Path = typer.Option(Path("out/eval_filter.json"), "--json", help="Where to write the JSON results."),
    plots: Path = typer.Option(Path("out/eval_filter"), "--plots", help="Folder for the side-by-side PNGs."),
    scenes: str = typer.Option(
        ",".join(EVAL_SCENES), help="Comma-separated: desk, sun, glossy (variants of the demo)."
    ),
    reference_spp: int = typer.Option(4096, help="Samples per pixel of the converged reference."),
    repeats: int = typer.Option(5, help="Timed runs of the filter and of OIDN (medians)."),
    seeds: str = typer.Option(
        "0",
        help="Seeds of the 16-spp frames: 'A', 'A-B' or 'A,B,C'; with several, "
        "per seed the ratio to unfiltered 1024 spp and its mean.",
    ),
):
    """Filtered 16 spp against unfiltered 16 / 1024 spp and OIDN, vs a converged reference.

    Example: mixray eval-filter --json out/eval_filter.json --scenes desk,sun,glossy --seeds 1-3
    """
    from tqdm import tqdm

    from .eval.filter_quality import evaluate_scene, save_panels
    from .io.bundled import demo_folder
    from .io.scene_file import load_scene

    names = [s.strip() for s in scenes.split(",") if s.strip()]
    for name in names:
        if name not in EVAL_SCENES:
            _fail(f"--scenes: unknown scene {name!r}; choose from {sorted(EVAL_SCENES)}")
    seed_list = _parse_seeds(seeds)
    os.makedirs(plots, exist_ok=True)
    result = {"scenes": {}, "seeds": seed_list}
    for name in names:
        scene = load_scene(demo_folder() / EVAL_SCENES[name])
        res = evaluate_scene(
            scene,
            reference_spp,
            repeats,
            seeds=seed_list,
            progress=lambda it, n=name: tqdm(it, desc=f"{n} frames", file=sys.stderr),
        )
        res["panels"] = save_panels(name, res.pop("images"), str(plots))
        result["scenes"][name] = res
        ratio = f", mean ratio to unfiltered1024 {res['ratio_to_unfiltered1024_mean']:.3f}" if "per_seed" in res else ""
        typer.echo(
            f"{name}: rmse unfiltered16 {res['rmse_unfiltered16']:.4g}, filtered16 {res['rmse_filtered16']:.4g}, "
            f"oidn16 {res['rmse_oidn16']:.4g}, unfiltered1024 {res['rmse_unfiltered1024']:.4g}, "
            f"equal-quality {res['equal_quality_spp']:.0f} spp, filter {res['filter_s_median'] * 1e3:.0f} ms{ratio}"
        )
    write_json(json_path, result)


def _parse_seeds(text: str) -> list[int]:
    """'3' -> [3], '1-3' -> [1, 2, 3], '0,5' -> [0, 5]; a bad list fails with the option's name."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            a, _, b = part.strip().partition("-")
            seeds += list(range(int(a), int(b) + 1)) if b else [int(a)]
    except ValueError:
        _fail(f"--seeds: expected 'A', 'A-B' or 'A,B,...' of non-negative integers, got {text!r}")
    if not seeds or min(seeds) < 0:
        _fail(f"--seeds: expected non-negative seeds, got {text!r}")
    return seeds


@app.command()
def flatland(
    json_path: Path = typer.Option(Path("out/flatland.json"), "--json", help="Where to write the JSON results."),
    plots: Path = typer.Option(Path("out/flatland"), "--plots", help="Folder for the PNG figures."),
    n: int = typer.Option(500, "--n", help="Random configurations in the sweep."),
    seed: int = typer.Option(0, help="Seed of the random configurations."),
):
    """Flatland Fourier analysis: the supplementary's Fig. 2 and a sweep of random set-ups.

    Example: mixray flatland --json out/flatland.json --plots out/flatland --n 500
    """
    from tqdm import tqdm

    from .analysis import flatland as fl

    os.makedirs(plots, exist_ok=True)
    fig2 = fl.analyse(fl.FIG2)
    fl.plot_fig2(fl.FIG2, str(plots / "fig2.png"))
    summary = fl.sweep(n, seed, progress=lambda it: tqdm(it, total=n, desc="flatland sweep", file=sys.stderr))
    fl.plot_sweep(summary, str(plots / "sweep.png"))
    result = {
        "fig2": {
            **{
                k: fig2[k]
                for k in ("measured_b95", "measured_b99", "estimate", "support_bound", "input_bands", "config")
            },
            "paper_true_band": fl.PAPER_FIG2["true_band"],
            "paper_estimate": fl.PAPER_FIG2["estimate"],
        },
        "random": {k: v for k, v in summary.items() if k != "results"},
        "random_configs": [
            {
                "config": r["config"],
                "measured_b95": r["measured_b95"],
                "measured_b99": r["measured_b99"],
                "estimate": r["estimate"],
            }
            for r in summary["results"]
        ],
        "rule": "band = smallest B holding 99 % (b95: 95 %) of the non-DC power; the same rule for Be, Bf, Brho",
    }
    write_json(json_path, result)
    typer.echo(json.dumps({"fig2": result["fig2"], "random": result["random"]}, indent=2, default=float))


def main() -> None:
    """The console script: the app, and a ``render`` that ends its process once written."""
    global _END_PROCESS_WHEN_DONE
    _END_PROCESS_WHEN_DONE = True
    app()


if __name__ == "__main__":
    main()
