"""``mixray eval``: mixray against physics, on scenes whose "real" world is known geometry.

Per scene of groundtruth.SCENES (inputs and ground truth in examples/groundtruth/NAME):
* methods, each a composite in environment radiance units (exposure 1):
  ``mixray_filtered16`` (4 x 4 spp + filter), ``mixray_unfiltered16``, ``mixray_unfiltered1024``
  (the buffers of 64 frames accumulated: our converged answer), ``path_equal_time`` (Mitsuba
  ``path``, every bounce as the truth, on the full mesh scene, at the largest power-of-two spp whose warm
  time fits mixray_filtered16's) and ``path_equal_time_oidn`` (that image through Intel Open
  Image Denoise, colour only);
* metrics against groundtruth.exr: RMSE, relMSE = mean((x - y)^2 / (y^2 + 0.01)), and FLIP
  (``flip-evaluator``, LDR, on sRGB of the images divided by the truth's 99.5th percentile);
* ``equal_quality_speedup``: the time path tracing needs to reach mixray_filtered16's RMSE,
  from a power law rmse = a t^b fitted to its convergence curve (4 .. 1024 spp, warm times;
  the fitted time also between measured points), over mixray_filtered16's warm frame time;
  ``extrapolated`` when beyond the curve;
* decomposition: filter error = RMSE(filtered16, converged), method error =
  RMSE(converged, truth), and the method error per region (virtual pixels; real pixels the
  virtual objects change (shadows, bounce); real pixels they do not change).
Timings: warm (kernels compiled and cached), medians, on this machine, in the same run.
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass, replace

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError
from ..io.atomic import write_text
from ..io.images import linear_to_srgb, read_exr
from ..io.scene_file import load_scene
from ..render.composite import composite
from ..render.pipeline import Renderer
from ..render.realgeometry import GeometrySettings, mode_label
from ..timing import warm_times
from . import groundtruth
from .filter_quality import mean_frames, rmse
from .peers import oidn
from .probe import PROBE_FILE, probe_environment
from .same_input import SameInputPeer, peer_curves, peer_record

METHODS = (
    "mixray_filtered16",
    "mixray_unfiltered16",
    "mixray_unfiltered1024",
    "path_equal_time",
    "path_equal_time_oidn",
)


def scene_folder(root: str, name: str) -> str:
    """The folder of ground-truth scene ``name`` under ``root`` (the repository's
    examples/groundtruth), checked for its files before any work starts."""
    folder = os.path.join(root, name)
    for f in ("scene.toml", "groundtruth.exr", "color.exr", "depth.exr", PROBE_FILE):
        if not os.path.isfile(os.path.join(folder, f)):
            raise InputError(
                os.path.join(folder, f),
                "--data",
                "missing: give the folder that holds the "
                "ground-truth scenes (examples/groundtruth in the repository; python "
                "examples/groundtruth/build.py makes them)",
            )
    return folder


def relmse(x, y) -> float:
    return float(np.mean((np.asarray(x, np.float64) - y) ** 2 / (np.asarray(y, np.float64) ** 2 + 0.01)))


def flip(x, y, white: float) -> float:
    import flip_evaluator

    def ldr(img):
        return np.ascontiguousarray(linear_to_srgb(np.clip(img / white, 0, 1)), np.float32)

    return float(flip_evaluator.evaluate(ldr(y), ldr(x), "LDR", applyMagma=False)[1])


def metrics(image, truth, white, time_s) -> dict:
    return {
        "rmse": rmse(image, truth),
        "relmse": relmse(image, truth),
        "flip": flip(image, truth, white),
        "time_s": time_s,
    }


def _warm_time(fn, repeats: int) -> tuple[float, object]:
    """(median warm wall time in s, the last result) of ``fn``."""
    times, result = warm_times(fn, repeats)
    return statistics.median(times), result


def path_convergence(mts_scene, truth, max_spp: int, repeats: int) -> tuple[list[dict], dict[int, np.ndarray]]:
    """RMSE and warm time of Mitsuba path tracing at 1, 2, 4, .. max_spp, and the images."""
    curve, images, spp = [], {}, 1
    while spp <= max_spp:
        t, images[spp] = _warm_time(
            lambda n=spp: groundtruth.render_image(mts_scene, n, seed=7), repeats if spp <= 64 else 1
        )
        curve.append({"spp": spp, "time_s": t, "rmse": rmse(images[spp], truth)})
        spp *= 2
    return curve, images


def time_to_reach(curve: list[dict], target_rmse: float) -> tuple[float, bool]:
    """Time for path tracing to reach ``target_rmse``, from the power law rmse = a t^b
    fitted (log-log least squares) over the curve points from 4 spp on (the lowest are
    dominated by fixed costs), also between the measured points; ``extrapolated``: the
    target lies below the curve's lowest RMSE."""
    pts = [c for c in curve if c["spp"] >= 4] or curve
    lt, le = np.log([c["time_s"] for c in pts]), np.log([c["rmse"] for c in pts])
    b, log_a = np.polyfit(lt, le, 1)
    t = float(np.exp((np.log(target_rmse) - log_a) / b)) if b < 0 else float("inf")
    return t, target_rmse < min(c["rmse"] for c in curve)


def virtual_surface_rays(buffers, rays_per_pixel: int = 64, seed: int = 5):
    """(world origins mi.Point3f, unit directions mi.Vector3f) of ``rays_per_pixel``
    cosine-distributed rays from every fully virtual pixel's surface (``buffers``: a
    frame's ``Buffers``), the origins 2 mm off the surface; None where no pixel is virtual."""
    virtual = (buffers.M < 1e-6).ravel()
    if not virtual.any():
        return None
    pos = np.repeat(buffers.position.reshape(-1, 3)[virtual], rays_per_pixel, 0)
    nrm = np.repeat(buffers.normal.reshape(-1, 3)[virtual], rays_per_pixel, 0)
    to_mi = lambda a: mi.Vector3f(*(mi.Float(a[:, i].astype(np.float32)) for i in range(3)))  # noqa: E731
    n = to_mi(nrm)
    rng = mi.PCG32(len(pos), initstate=seed)
    d = mi.Frame3f(n).to_world(mi.warp.square_to_cosine_hemisphere(mi.Point2f(rng.next_float32(), rng.next_float32())))
    return mi.Point3f(to_mi(pos)) + n * 2e-3, d


def occlusion_agreement(renderer: Renderer, gt, buffers: dict, rays_per_pixel: int = 64, seed: int = 5) -> dict:
    """Where mixray's real world (the march, or the real shapes of the scene's
    ``real_geometry`` mode) and the true real geometry disagree, seen from the virtual
    surfaces: cosine-distributed rays from every fully virtual pixel's surface, traced by
    ``Renderer.real_world`` (what mixray knows) and against the real shapes (truth).
    ``missed_occluders``: fraction of rays the truth blocks and the march lets through (real
    surfaces off-screen or hidden behind others), the leading cause of too-bright virtual
    objects; ``false_occluders``: the reverse (the depth map's surfaces taken as solid)."""
    rays = virtual_surface_rays(buffers, rays_per_pixel, seed)
    if rays is None:
        return {"rays": 0, "missed_occluders": None, "false_occluders": None}
    origin, d = rays
    ss_hit, _ = renderer.real_world.occlusion(origin, d, mi.Bool(True))
    real = groundtruth.real_scene(gt)  # kept alive until the lazy ray_test result is evaluated
    true_hit = real.ray_test(mi.Ray3f(origin, d))
    dr.eval(ss_hit, true_hit)
    ss_hit, true_hit = np.array(ss_hit), np.array(true_hit)
    return {
        "rays": int(len(ss_hit)),
        "true_occluded": float(true_hit.mean()),
        "mixray_occluded": float(ss_hit.mean()),
        "missed_occluders": float((true_hit & ~ss_hit).mean()),
        "false_occluders": float((ss_hit & ~true_hit).mean()),
    }


def _mixray_runs(renderer: Renderer, repeats: int) -> dict:
    """mixray's images of one scene and mode: filtered and unfiltered 16 spp (seed 1) and the
    converged buffers (64 frames), with their warm times (s)."""
    t_ours, frame = _warm_time(lambda: renderer.render(seed=1, filtered=True), repeats)
    t_unf, _ = _warm_time(lambda: renderer.render(seed=1, filtered=False), repeats)
    t0 = time.perf_counter()
    converged, converged_buf = mean_frames(renderer, range(100, 164))
    return {
        "frame": frame,
        "t_ours": t_ours,
        "t_unf": t_unf,
        "converged": converged,
        "converged_buf": converged_buf,
        "t_1024": time.perf_counter() - t0,
        "unfiltered": composite(frame.buffers, renderer.scene.capture.color, frame.exposure)[0],
    }


def _mode_runs(scene, modes: list[GeometrySettings], repeats: int, say) -> dict:
    """{mode label: (Renderer, ``_mixray_runs``)} of ``scene`` in each real-geometry mode;
    ``say(label)`` before each."""
    runs = {}
    for geometry in modes:
        say(mode_label(geometry))
        renderer = Renderer(replace(scene, geometry=geometry))
        runs[mode_label(geometry)] = (renderer, _mixray_runs(renderer, repeats))
    return runs


@dataclass
class _RecordContext:
    """What every per-mode record of a scene reads: the scene's ``name``, its ``truth``
    image, the full-knowledge peer's convergence ``curve``, the ``occlusions`` per mode
    label, whether to run the same-input peer, and the progress callback."""

    name: str
    truth: np.ndarray
    curve: list
    occlusions: dict
    same_input: bool
    say: object


def mode_records(runs: dict, context: _RecordContext) -> dict:
    """Per mode label of ``runs`` ({label: (Renderer, _mixray_runs)}), its record: mixray
    against the truth, the occlusion agreement, the equal-quality speed-up over full path
    tracing and, with ``context.same_input``, the same-input peer's fields (one peer per
    real-world knowledge: the depth mesh, or it and the planes)."""
    records, peers, truth = {}, {}, context.truth
    for label, (r, run) in runs.items():
        occlusion = context.occlusions[label]
        filter_error = rmse(run["frame"].composite, run["converged"])
        peer_fields = {}
        if context.same_input:
            planes = r.real_geometry.planes if r.real_geometry is not None else []
            key = len(planes) > 0
            if key not in peers:
                context.say(f"{context.name}: same-input peer ({'depth mesh + planes' if key else 'depth mesh'})")
                geometry = r.real_geometry if key else None
                peer = SameInputPeer.of(r.scene, r.realmap.depth_filled_m, run["converged_buf"], r.exposure, geometry)
                peers[key] = peer_curves(peer)
            peer_fields = peer_record(peers[key], truth, filter_error, run["t_ours"])
        rmse16 = rmse(run["frame"].composite, truth)
        records[label] = {
            "real_geometry": r.scene.geometry.mode,
            "extend_planes": r.scene.geometry.extend_planes,
            "rmse_filtered16": rmse16,
            "method_error_rmse": rmse(run["converged"], truth),
            "filter_error_rmse": filter_error,
            "missed_occluders": occlusion["missed_occluders"],
            "false_occluders": occlusion["false_occluders"],
            "frame_s_median": run["t_ours"],
            "equal_quality_speedup": time_to_reach(context.curve, rmse16)[0] / run["t_ours"],
            **peer_fields,
        }
    return records


def evaluate(
    name: str,
    folder: str,
    repeats: int = 3,
    max_spp: int = 1024,
    progress=None,
    modes: list[GeometrySettings] | None = None,
    same_input: bool = True,
    probe: bool = True,
) -> dict:
    """The scene's record (module docstring) for the first of ``modes`` (default: the
    scene's own real-geometry mode), and in ``by_mode`` a summary for each mode, with the
    same-input peer's fields (``eval.same_input``) unless ``same_input`` is False; with
    ``probe``, ``by_mode_probe`` holds the same for mixray and the same-input peer lit by
    the scene's probe map (``eval.probe``)."""
    say = progress or (lambda _msg: None)
    scene = load_scene(os.path.join(folder, "scene.toml"))
    t = read_exr(os.path.join(folder, "groundtruth.exr"))
    truth = np.stack([t[c] for c in "RGB"], -1)
    white = float(np.percentile(truth, 99.5))
    modes = modes or [scene.geometry]
    runs = _mode_runs(scene, modes, repeats, lambda label: say(f"{name}: mixray 16 and 1024 spp, {label}"))
    _, ours = next(iter(runs.values()))
    frame, t_ours, converged, converged_buf = ours["frame"], ours["t_ours"], ours["converged"], ours["converged_buf"]

    say(f"{name}: Mitsuba path tracing, convergence curve")
    mts = groundtruth.mitsuba_scene(groundtruth.SCENES[name], scene.environment, scene.objects)
    curve, path_images = path_convergence(mts, truth, max_spp, repeats)
    fits = [c for c in curve if c["time_s"] <= t_ours] or curve[:1]
    equal = fits[-1]
    path_img = path_images[equal["spp"]]
    t_oidn, oidn_img = _warm_time(lambda: oidn(path_img), repeats)

    images = {
        "groundtruth": truth,
        "mixray_filtered16": frame.composite,
        "mixray_unfiltered16": ours["unfiltered"],
        "mixray_unfiltered1024": converged,
        "path_equal_time": path_img,
        "path_equal_time_oidn": oidn_img,
    }
    times = {
        "mixray_filtered16": t_ours,
        "mixray_unfiltered16": ours["t_unf"],
        "mixray_unfiltered1024": ours["t_1024"],
        "path_equal_time": equal["time_s"],
        "path_equal_time_oidn": equal["time_s"] + t_oidn,
    }
    methods = {m: metrics(images[m], truth, white, times[m]) for m in METHODS}
    methods["path_equal_time"]["spp"] = equal["spp"]
    target = methods["mixray_filtered16"]["rmse"]
    t_needed, extrapolated = time_to_reach(curve, target)

    # Where the method error lives.
    m_virtual = converged_buf.M < 1
    changed = (~m_virtual) & (np.abs(truth - scene.capture.color).max(-1) > 0.02 * white)
    regions = {"virtual_pixels": m_virtual, "real_changed_by_virtual": changed, "real_unchanged": ~m_virtual & ~changed}
    method_regions = {
        k: {
            "fraction": float(v.mean()),
            "rmse": rmse(converged[v], truth[v]) if v.any() else None,
            "share_of_squared_error": float(
                ((converged[v] - truth[v]) ** 2).sum() / max(((converged - truth) ** 2).sum(), 1e-30)
            ),
        }
        for k, v in regions.items()
    }
    # Even a perfect filter leaves the method error: the speed-up it would allow.
    t_method, _ = time_to_reach(curve, rmse(converged, truth))
    occlusions = {
        label: occlusion_agreement(r, groundtruth.SCENES[name], run["frame"].buffers)
        for label, (r, run) in runs.items()
    }
    context = _RecordContext(name, truth, curve, occlusions, same_input, say)
    by_mode = mode_records(runs, context)
    by_mode_probe = {}
    if probe:  # the same modes lit by the probe map; the truth and the full-knowledge peer's curve unchanged
        lit = replace(scene, environment=probe_environment(folder))
        probe_runs = _mode_runs(lit, modes, repeats, lambda label: say(f"{name}: probe protocol, mixray, {label}"))
        by_mode_probe = mode_records(probe_runs, context)
    return {
        "methods": methods,
        "real_geometry": mode_label(modes[0]),
        "by_mode": by_mode,
        "by_mode_probe": by_mode_probe,
        "speedup_if_filter_error_were_zero": t_method / t_ours,
        "occlusion_from_virtual_surfaces": occlusions[mode_label(modes[0])],
        "equal_quality_speedup": t_needed / t_ours,
        "equal_quality_path_time_s": t_needed,
        "equal_quality_extrapolated": extrapolated,
        "filter_error_rmse": rmse(frame.composite, converged),
        "method_error_rmse": rmse(converged, truth),
        "method_error_regions": method_regions,
        "path_convergence": curve,
        "resolution": [truth.shape[1], truth.shape[0]],
        "images": images,
    }


def plot_scene(name: str, result: dict, out_dir: str) -> list[str]:
    """Side-by-side images with error heat maps, and error against time (PNG files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images, truth = result["images"], result["images"]["groundtruth"]
    white = float(np.percentile(truth, 99.5))
    shown = ["groundtruth", "mixray_filtered16", "path_equal_time", "path_equal_time_oidn"]
    fig, ax = plt.subplots(2, 4, figsize=(20, 8))
    for i, k in enumerate(shown):
        ax[0, i].imshow(linear_to_srgb(np.clip(images[k] / white, 0, 1)))
        ax[0, i].set_title(k if k == "groundtruth" else f"{k}  rmse {result['methods'][k]['rmse']:.4f}")
        ax[0, i].axis("off")
    vmax = np.percentile(np.abs(images["mixray_unfiltered16"] - truth).mean(-1), 99)
    for i, k in enumerate(["mixray_unfiltered1024", "mixray_filtered16", "path_equal_time", "path_equal_time_oidn"]):
        im = ax[1, i].imshow(np.abs(images[k] - truth).mean(-1), cmap="inferno", vmin=0, vmax=vmax)
        ax[1, i].set_title(f"|{k} - truth|")
        ax[1, i].axis("off")
    fig.colorbar(im, ax=ax[1, :], fraction=0.02)
    fig.suptitle(f"{name}: ground truth and methods (top), absolute error (bottom)")
    panels = os.path.join(out_dir, f"{name}_images.png")
    fig.savefig(panels, dpi=60)
    plt.close(fig)

    fig, a = plt.subplots(figsize=(6.5, 4.5))
    curve = result["path_convergence"]
    a.loglog([c["time_s"] for c in curve], [c["rmse"] for c in curve], "o-", label="Mitsuba path (1..1024 spp)")
    for k, marker in (
        ("mixray_filtered16", "*"),
        ("mixray_unfiltered16", "s"),
        ("mixray_unfiltered1024", "D"),
        ("path_equal_time_oidn", "^"),
    ):
        m = result["methods"][k]
        a.loglog([m["time_s"]], [m["rmse"]], marker, markersize=11, label=k)
    a.axhline(result["method_error_rmse"], color="grey", ls="--", lw=1, label="mixray method error (converged)")
    a.set_xlabel("wall time, warm (s)")
    a.set_ylabel("RMSE vs ground truth")
    a.set_title(f"{name}: error against time")
    a.legend(fontsize=8)
    fig.tight_layout()
    plot = os.path.join(out_dir, f"{name}_error_vs_time.png")
    fig.savefig(plot, dpi=80)
    plt.close(fig)
    return [panels, plot]


def _mode_row(label: str, m: dict) -> str:
    """The report's table row of one mode's record."""
    peer = "- | - | -"
    if "speedup_vs_peer" in m:
        peer = f"{m['peer_method_error_rmse']:.4f} | {m['speedup_vs_peer']:.1f}x | {m['speedup_vs_peer_oidn']:.1f}x"
    return (
        f"| {label} | {m['rmse_filtered16']:.4f} | {m['method_error_rmse']:.4f} | {m['filter_error_rmse']:.4f} "
        f"| {m['missed_occluders']:.1%} | {m['false_occluders']:.1%} | {m['frame_s_median']:.3f} "
        f"| {m['equal_quality_speedup']:.1f}x | {peer} |"
    )


def write_report(results: dict, out_dir: str, machine: str) -> str:
    """report.md: per scene the metrics table, images, error maps and error-vs-time plot."""
    lines = [
        "# mixray against path-traced ground truth",
        "",
        "Regions: virtual pixels; real pixels the virtual objects change (|truth - L_cam| > 2 % of "
        "white); the rest. Occlusion: rays from virtual surfaces blocked by the true real geometry "
        "but not by mixray's real world in its mode (missed occluders), and the reverse.",
        "",
        f"Machine: {machine}. Times warm, medians, measured in one run.",
        "",
    ]
    for name, r in results.items():
        lines += [f"## {name}", "", "| method | RMSE | relMSE | FLIP | time (s) |", "|---|---|---|---|---|"]
        for m, v in r["methods"].items():
            extra = f" ({v['spp']} spp)" if "spp" in v else ""
            lines.append(f"| {m}{extra} | {v['rmse']:.4f} | {v['relmse']:.4f} | {v['flip']:.4f} | {v['time_s']:.3f} |")
        why = " (extrapolated beyond 1024 spp)" if r["equal_quality_extrapolated"] else ""
        lines += [
            "",
            f"equal_quality_speedup: **{r['equal_quality_speedup']:.1f}x**{why}; filter error "
            f"{r['filter_error_rmse']:.4f}, method error {r['method_error_rmse']:.4f}. With no filter "
            f"error at all (mixray's converged answer in 16-spp time) the speed-up would be "
            f"{r['speedup_if_filter_error_were_zero']:.1f}x: the method error caps it.",
            "",
            "| method-error region | pixels | RMSE | share of squared error |",
            "|---|---|---|---|",
        ]
        for k, v in r["method_error_regions"].items():
            lines.append(
                f"| {k} | {v['fraction']:.1%} | {v['rmse'] if v['rmse'] is None else round(v['rmse'], 4)} | "
                f"{v['share_of_squared_error']:.1%} |"
            )
        lines += [
            "",
            "| real geometry | RMSE filtered 16 | method error | filter error | missed occluders | false occluders "
            "| frame (s) | vs full path tracing | same-input peer: method error | vs peer | vs peer + OIDN |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [_mode_row(label, m) for label, m in r["by_mode"].items()]
        lines += [_mode_row(f"{label}, probe", m) for label, m in r.get("by_mode_probe", {}).items()]
        lines += [
            "",
            "probe: mixray and the same-input peer lit by the map path traced at the objects' centre "
            "(`eval/probe.py`), the truth unchanged. "
            "vs full path tracing: Mitsuba path on the true scene reaching mixray's RMSE against the truth; "
            "same-input peer (`eval/same_input.py`): Debevec differential rendering with Mitsuba on what "
            "mixray knows, each method against its own converged answer (mixray filtered 16 vs converged "
            "mixray), equal-quality times from fitted power laws.",
        ]
        occ = r["occlusion_from_virtual_surfaces"]
        if occ["rays"]:
            lines += [
                "",
                f"Rays from virtual surfaces: truly occluded {occ['true_occluded']:.1%}, occluded for "
                f"mixray ({r['real_geometry']}) {occ['mixray_occluded']:.1%}; missed occluders "
                f"{occ['missed_occluders']:.1%}, false occluders {occ['false_occluders']:.1%}.",
            ]
        lines += ["", f"![{name}]({name}_images.png)", "", f"![{name} error vs time]({name}_error_vs_time.png)", ""]
    lines += [
        "## Causes of the method error",
        "",
        "* Missed occluders: a real occluder outside the image (or behind a visible surface) "
        "does not block or reflect for mixray's screen-space march; the hybrid mode and the extended "
        "planes answer part of them (the per-mode table above). The virtual objects, lit by sky the "
        "true scene hides, carry most of the squared method error (the virtual_pixels rows above).",
        "* Diffuse-only real surfaces: none here by construction (the synthetic real surfaces are diffuse).",
        "* Bounces: the truth holds every bounce of light. A real hit's radiance is L_cam, which holds "
        "all of the real room's bounces, times its pixel's E_rv / E_r (the shadowed bounce: the "
        "objects' shadow on the room, once); a virtual hit's radiance is its direct light alone, and "
        "a real pixel's bounce light from other real pixels keeps the plate.",
        "* Depth quantisation: none here (exact float depth); on Kinect data it adds to the misses.",
        "* Real pixels the virtual objects do not change keep L_cam up to the E_rv / E_r noise.",
        "",
    ]
    path = os.path.join(out_dir, "report.md")
    write_text(path, "\n".join(lines) + "\n")
    return path
