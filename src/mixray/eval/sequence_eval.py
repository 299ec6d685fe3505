"""``mixray eval-seq``: flicker and accuracy of sequences, per frame filtering against
temporal reuse.

Two sequences:
* ``synthetic``: the ground-truth "desk" scene (``groundtruth.desk_real``) seen by a camera
  that slides 12 cm and turns 4 degrees over ``FRAMES`` frames at 320 x 240
  (``camera_path``), Spot keyframed to jump 12 cm between frames ``JUMP - 1`` and ``JUMP``
  (examples/eval_seq/scene.toml). Per frame, cached by ``build_synthetic``
  (scripts/build_eval_seq.py): the plate (Mitsuba ``path`` of the real-only scene), the
  truth (real + virtual) and the reference, a converged mixray frame (its unfiltered buffers
  over ``REFERENCE_SPP`` samples a pixel, then composited).
* ``fr1_360``: the bundled five TUM frames (examples/tum_fr1_360, fused map as
  ``render-seq``), its reference mixray at ``FR1_REFERENCE_SPP``; no truth.

Methods, each at the scene's 16 spp a frame, frame n with seed ``SEED + n``: ``spatial``
(the filter alone), ``temporal`` (``render.temporal`` then the narrowed filter), ``oidn``
(Intel Open Image Denoise on the unfiltered frame, per frame). Per method: ``rmse`` against
the reference, ``rmse_truth`` against the truth, ``temporal_error`` = RMSE over the pixels
seen in both of (frame_t - reproject(frame_t-1)) minus the same for the reference, means
over frames, each with the noise of its reference taken out (``corrected_rmse``, from the
reference's two independent halves; ``*_raw`` without); the synthetic temporal record adds ``worst_frame_ratio`` (max over frames of
its RMSE over spatial's) and ``recovery_frames`` (frames after the jump until that ratio
is within 10 % of its mean over the ``STEADY_FRAMES`` frames before the jump: the ratio, not
the RMSE, since the frames after the jump show the object elsewhere). Reprojection:
``temporal.warp`` on the spatial run's surfaces (position, normal, object id).
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import replace

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError
from ..io.images import read_exr, write_exr
from ..io.scene_file import load_scene
from ..render.camera import pixel_centre_rays
from ..render.capture import Capture
from ..render.composite import composite
from ..render.environment import euler_xyz_matrix
from ..render.pipeline import Renderer
from ..render.realgeometry import GeometrySettings
from ..render.temporal import Geometry, TemporalAccumulator, View, pixel_centre_points, warp
from ..render.virtual import placement_at
from . import groundtruth
from .filter_quality import corrected_rmse, mean_frames, oidn_denoise, rmse
from .peers import mitsuba_sensor

FRAMES = 24
JUMP = 16
STEADY_FRAMES = 4
SEED = 100
PLATE_SPP = 64
TRUTH_SPP = 64
REFERENCE_SPP = 1024
FR1_REFERENCE_SPP = 256
REFERENCE_SECONDARY = 64  # the reference's secondary samples per primary (aa stays the scene's)
METHODS = ("spatial", "temporal", "oidn")
SCENE_FILE = "scene.toml"
FR1_SCENE = os.path.join("..", "tum_fr1_360", "scene.toml")
# The real geometry the cached references are rendered with, and the frames evaluated against
# them: fixed here, not the scenes' (or the default's), so that a change of the default does
# not leave the cache stale (the temporal filter's error does not depend on it).
CACHE_GEOMETRY = GeometrySettings(mode="hybrid", extend_planes=False)


def load_cached_scene(path: str):
    """The scene file at ``path`` with the cache's real geometry."""
    return replace(load_scene(path), geometry=CACHE_GEOMETRY)


def camera_path(frames: int = FRAMES, pitch_deg: float = groundtruth.SCENES["desk"].pitch_deg) -> list[np.ndarray]:
    """Camera-to-world per frame: x from -6 to +6 cm and yaw from -2 to +2 degrees (turning
    with the slide), pitched down as the still ground-truth camera."""
    poses = []
    for t in np.linspace(0.0, 1.0, frames):
        pose = groundtruth.camera_pose(pitch_deg)
        pose[:3, :3] = euler_xyz_matrix((0.0, -2.0 + 4.0 * t, 0.0)) @ pose[:3, :3]
        pose[0, 3] = -0.06 + 0.12 * t
        poses.append(pose)
    return poses


def frame_path(folder: str, n: int) -> str:
    return os.path.join(folder, f"frame_{n:02d}.exr")


def read_rgb(path: str, name: str) -> np.ndarray:
    ch = read_exr(path)
    return np.stack([ch[f"{name}.{c}"] for c in "RGB"], -1).astype(np.float32)


class TruthScene:
    """The synthetic sequence's Mitsuba scenes (real only; real + virtual, objects movable)
    and ray casts through our pixel centres."""

    def __init__(self, scene):
        self.gt = groundtruth.SCENES["desk"]
        self.objects = scene.objects
        self.real = groundtruth.mitsuba_scene(self.gt, scene.environment, ())
        self.full = groundtruth.mitsuba_scene(self.gt, scene.environment, scene.objects)
        self.params = mi.traverse(self.full)
        self.rest = {
            k: np.array(self.params[k], np.float64).reshape(-1, 3)
            for k in self.params.keys()
            if k.startswith("virtual_") and k.endswith(("vertex_positions", "vertex_normals"))
        }

    def place(self, frame: int) -> None:
        """The virtual objects at their keyframed placement of ``frame``."""
        for i, obj in enumerate(self.objects):
            delta = placement_at(obj, frame).matrix() @ np.linalg.inv(obj.placement.matrix())
            linear = delta[:3, :3]
            for key, rest in self.rest.items():
                if not key.startswith(f"virtual_{i}_"):
                    continue
                if key.endswith("vertex_positions"):
                    moved = rest @ linear.T + delta[:3, 3]
                else:
                    moved = rest @ np.linalg.inv(linear)
                    moved /= np.maximum(np.linalg.norm(moved, axis=1, keepdims=True), 1e-30)
                self.params[key] = mi.Float(moved.astype(np.float32).ravel())
        self.params.update()

    def render(self, scene, pose: np.ndarray, spp: int, seed: int) -> np.ndarray:
        gt = self.gt
        sensor = mi.load_dict(mitsuba_sensor(gt.intrinsics, pose, gt.width, gt.height, spp))
        return np.array(mi.render(scene, sensor=sensor, spp=spp, seed=seed), np.float32)[..., :3]

    def depth(self, pose: np.ndarray) -> np.ndarray:
        """z-depth (m) of the real surfaces through our pixel centres."""
        gt = self.gt
        origin, direction, dir_z = pixel_centre_rays(gt.intrinsics, pose, gt.width, gt.height)
        si = mi.load_dict({"type": "scene", **gt.real()}).ray_intersect(mi.Ray3f(origin, direction))
        return np.array(dr.select(si.is_valid(), si.t * dir_z, 0.0), np.float32).reshape(gt.height, gt.width)


def synthetic_capture(truth: TruthScene, plate: np.ndarray, pose: np.ndarray) -> Capture:
    return Capture(plate, truth.depth(pose), truth.gt.intrinsics, pose, exposure=1.0)


def place_objects(renderer: Renderer, frame: int) -> None:
    for i, obj in enumerate(renderer.scene.objects):
        if obj.keyframes:
            renderer.move_object(i, placement_at(obj, frame))


def converged(renderer: Renderer, spp: int, seed: int) -> np.ndarray:
    """A converged mixray composite: the unfiltered buffers averaged over ``spp`` samples a
    pixel (passes of aa x REFERENCE_SECONDARY, seeds ``seed`` ..), then composited."""
    aa = renderer.scene.trace.aa
    secondary = min(REFERENCE_SECONDARY, max(1, spp // aa))
    passes = max(1, spp // (aa * secondary))
    return mean_frames(renderer, range(seed, seed + passes), secondary=secondary)[0]


def build_synthetic(folder: str, progress=print) -> None:
    """Write ``frame_NN.exr`` (plate, truth, reference) of the synthetic sequence into
    ``folder``/synthetic, the truth and the reference as two independent halves (``_a``,
    ``_b``); seeded (plate 1000 + n, truth halves 2000 + 100 n + k, reference halves
    10000 + 100 n + 10 k + pass)."""
    scene = load_cached_scene(os.path.join(folder, SCENE_FILE))
    truth = TruthScene(scene)
    out = os.path.join(folder, "synthetic")
    os.makedirs(out, exist_ok=True)
    renderer = None
    for n, pose in enumerate(camera_path()):
        t0 = time.perf_counter()
        truth.place(n)
        plate = truth.render(truth.real, pose, PLATE_SPP, 1000 + n)
        truth_halves = [truth.render(truth.full, pose, TRUTH_SPP // 2, 2000 + 100 * n + k) for k in (0, 1)]
        capture = synthetic_capture(truth, plate, pose)
        if renderer is None:
            renderer = Renderer(replace(scene, capture=capture))
        else:
            renderer.set_capture(capture)
        place_objects(renderer, n)
        halves = [converged(renderer, REFERENCE_SPP // 2, 10000 + 100 * n + 10 * k) for k in (0, 1)]
        images = {"plate": plate, "truth_a": truth_halves[0], "truth_b": truth_halves[1]}
        # Half floats (2^-11 relative): far below the errors the cache serves to measure.
        write_exr(frame_path(out, n), {**images, "reference_a": halves[0], "reference_b": halves[1]}, half=True)
        progress(f"synthetic frame {n}: {time.perf_counter() - t0:.1f} s")


def fr1_frames(folder: str):
    """(scene, [(capture, surface)] per selected frame, exposure) of the bundled fr1_360 sequence."""
    from ..sequence.batch import frame_surface, fuse, sequence_exposure

    scene = load_cached_scene(os.path.join(folder, FR1_SCENE))
    fused, failures = fuse(scene)
    if failures:
        raise InputError(scene.path, "sequence", f"frames that do not load: {failures}")
    exposure = sequence_exposure(scene, fused)
    frames = []
    for i in range(len(scene.sequence.numbers)):
        capture, surface, _ = frame_surface(scene, i, fused)
        frames.append((replace(capture, exposure=exposure), surface))
    return scene, frames


def build_fr1(folder: str, progress=print) -> None:
    """Write ``fr1_360/frame_NN.exr`` (the reference's two halves) for the bundled fr1_360
    frames; seeded (20000 + 100 n + 10 k + pass)."""
    scene, frames = fr1_frames(folder)
    out = os.path.join(folder, "fr1_360")
    os.makedirs(out, exist_ok=True)
    renderer = None
    for n, (capture, surface) in enumerate(frames):
        t0 = time.perf_counter()
        if renderer is None:
            renderer = Renderer(replace(scene, capture=capture), surface=surface)
        else:
            renderer.set_capture(capture, surface)
        halves = [converged(renderer, FR1_REFERENCE_SPP // 2, 20000 + 100 * n + 10 * k) for k in (0, 1)]
        write_exr(frame_path(out, n), {"reference_a": halves[0], "reference_b": halves[1]}, half=True)
        progress(f"fr1_360 frame {n}: {time.perf_counter() - t0:.1f} s")


def surface(buffers, view: View) -> tuple[Geometry, np.ndarray, View]:
    """What ``temporal.warp`` reprojects a composite with: the visible surface of a frame
    (camera z, normal, object id as key), its world points at the pixel centres (m) and the
    frame's view."""
    z, points = pixel_centre_points(buffers.position, view)
    return Geometry(z, buffers.normal, buffers.object_id.astype(np.int32)), points, view


def run_methods(prepare, frames: int, progress=None) -> dict:
    """Each method's composites over ``frames`` frames, the spatial run's surfaces, and the
    temporal run's wall times (s: whole frame, temporal stage). ``prepare(n)``: the Renderer
    set to frame n (capture, objects)."""
    history = TemporalAccumulator()
    images = {m: [] for m in METHODS}
    surfaces, frame_s, stage_s = [], [], []
    for n in range(frames):
        renderer = prepare(n)
        spatial = renderer.render(seed=SEED + n)
        t0 = time.perf_counter()
        temporal = renderer.render(seed=SEED + n, history=history)
        frame_s.append(time.perf_counter() - t0)
        stage_s.append(temporal.timings_s["temporal"])
        unfiltered = composite(spatial.buffers, renderer.scene.capture.color, renderer.exposure)[0]
        images["spatial"].append(spatial.composite)
        images["temporal"].append(temporal.composite)
        images["oidn"].append(oidn_denoise(unfiltered, spatial, renderer.scene))
        capture = renderer.scene.capture
        surfaces.append(surface(spatial.buffers, View(capture.intrinsics, capture.cam_to_world)))
        if progress:
            progress(f"frame {n}: {frame_s[-1]:.2f} s, temporal stage {stage_s[-1] * 1e3:.0f} ms")
    return {"images": images, "surfaces": surfaces, "frame_s": frame_s, "stage_s": stage_s}


def frame_differences(images: dict, surfaces: list) -> list[tuple[dict, np.ndarray]]:
    """Per frame t >= 1: ({name: image_t - reproject(image_t-1)} for each sequence of
    ``images`` (name -> list of H x W x 3), the pixels seen in both)."""
    settings = TemporalAccumulator().settings
    names = list(images)
    out = []
    for t in range(1, len(surfaces)):
        (prev, _, prev_view), (cur, points, _) = surfaces[t - 1], surfaces[t]
        stacked = np.concatenate([images[k][t - 1] for k in names], axis=-1)
        warped, valid = warp(prev, prev_view, stacked, points, cur, settings)
        out.append(({k: images[k][t] - warped[..., 3 * i : 3 * i + 3] for i, k in enumerate(names)}, valid))
    return out


def records(run: dict, reference: tuple[list, list], truth: tuple[list, list] | None) -> dict:
    """Per method: rmse (vs the reference), rmse_truth, temporal_error (means over frames),
    each against a noise-free version of its reference (``corrected_rmse``), the plain ones
    as ``*_raw``, and the per-frame series."""
    ref = [(a + b) / 2 for a, b in zip(*reference)]
    images = {**run["images"], "reference": ref, "reference_a": reference[0], "reference_b": reference[1]}
    diffs = frame_differences(images, run["surfaces"])
    out = {}
    for m in METHODS:
        imgs = run["images"][m]
        per_rmse = [corrected_rmse(x - r, a - b) for x, r, a, b in zip(imgs, ref, *reference)]
        per_diff = [
            corrected_rmse((d[m] - d["reference"])[v], (d["reference_a"] - d["reference_b"])[v]) for d, v in diffs
        ]
        rec = {
            "rmse": float(np.mean(per_rmse)),
            "temporal_error": float(np.mean(per_diff)),
            "rmse_raw": float(np.mean([rmse(x, r) for x, r in zip(imgs, ref)])),
            "temporal_error_raw": float(np.mean([rmse((d[m] - d["reference"])[v], 0.0) for d, v in diffs])),
        }
        if truth is not None:
            rec["rmse_truth"] = float(
                np.mean([corrected_rmse(x - (a + b) / 2, a - b) for x, a, b in zip(imgs, *truth)])
            )
        rec["per_frame"] = {"rmse": per_rmse, "temporal_error": per_diff}
        out[m] = rec
    return out


def recovery_frames(ratios: list, jump: int = JUMP, steady_frames: int = STEADY_FRAMES) -> int | None:
    """Frames after the jump (frame ``jump`` = 0) until the per-frame error ``ratios`` (a
    method's RMSE over spatial filtering's on the same frame, so that what the frames show
    cancels) are back within 10 % of their mean over the ``steady_frames`` frames before it;
    None if never."""
    steady = float(np.mean(ratios[jump - steady_frames : jump]))
    for k, e in enumerate(ratios[jump:]):
        if e <= 1.1 * steady:
            return k
    return None


def check_data(folder: str) -> None:
    """Every cached file present, before any work (InputError naming the first missing)."""
    needed = [
        os.path.join(folder, SCENE_FILE),
        *(frame_path(os.path.join(folder, "synthetic"), n) for n in range(FRAMES)),
    ]
    needed.append(frame_path(os.path.join(folder, "fr1_360"), 0))
    for path in needed:
        if not os.path.isfile(path):
            raise InputError(path, "--data", "missing: python scripts/build_eval_seq.py builds the eval-seq cache")


def evaluate_synthetic(folder: str, progress=None) -> tuple[dict, dict]:
    """(records with the temporal extras, the run) of the synthetic sequence."""
    scene = load_cached_scene(os.path.join(folder, SCENE_FILE))
    truth_scene = TruthScene(scene)
    poses = camera_path()
    cached = [frame_path(os.path.join(folder, "synthetic"), n) for n in range(FRAMES)]
    state = {}

    def prepare(n):
        capture = synthetic_capture(truth_scene, read_rgb(cached[n], "plate"), poses[n])
        if "renderer" not in state:
            state["renderer"] = Renderer(replace(scene, capture=capture))
        else:
            state["renderer"].set_capture(capture)
        place_objects(state["renderer"], n)
        return state["renderer"]

    run = run_methods(prepare, FRAMES, progress)
    reference = tuple([read_rgb(p, f"reference_{h}") for p in cached] for h in "ab")
    truth = tuple([read_rgb(p, f"truth_{h}") for p in cached] for h in "ab")
    rec = records(run, reference, truth)
    ratios = [a / b for a, b in zip(rec["temporal"]["per_frame"]["rmse"], rec["spatial"]["per_frame"]["rmse"])]
    rec["temporal"]["worst_frame_ratio"] = float(max(ratios))
    rec["temporal"]["recovery_frames"] = recovery_frames(ratios)
    rec["temporal"]["per_frame"]["ratio_to_spatial"] = ratios
    run["reference"] = [(a + b) / 2 for a, b in zip(*reference)]
    return rec, run


def evaluate_fr1(folder: str, progress=None) -> dict:
    scene, frames = fr1_frames(folder)
    cached = [frame_path(os.path.join(folder, "fr1_360"), n) for n in range(len(frames))]
    for path in cached:
        if not os.path.isfile(path):
            raise InputError(path, "--data", "missing: python scripts/build_eval_seq.py fr1_360 builds it")
    state = {}

    def prepare(n):
        capture, surf = frames[n]
        if "renderer" not in state:
            state["renderer"] = Renderer(replace(scene, capture=capture), surface=surf)
        else:
            state["renderer"].set_capture(capture, surf)
        return state["renderer"]

    run = run_methods(prepare, len(frames), progress)
    return records(run, tuple([read_rgb(p, f"reference_{h}") for p in cached] for h in "ab"), None)


def side_by_side(run: dict) -> list[np.ndarray]:
    """Per frame, spatial | temporal | OIDN | reference, 8-bit sRGB."""
    from ..io.images import linear_to_srgb

    panels = [run["images"][m] for m in METHODS] + [run["reference"]]
    return [
        np.round(255 * linear_to_srgb(np.clip(np.concatenate(row, axis=1), 0, 1))).astype(np.uint8)
        for row in zip(*panels)
    ]


def plot(synthetic: dict, run: dict, folder: str) -> list[str]:
    """eval_seq_curves.png (per-frame RMSE and temporal error of each method) and
    eval_seq_jump.png (frames JUMP - 1 .. JUMP + 2, spatial / temporal / reference rows) in
    ``folder``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.images import linear_to_srgb

    os.makedirs(folder, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for m in METHODS:
        series = synthetic[m]["per_frame"]
        axes[0].plot(series["rmse"], label=m)
        axes[1].plot(range(1, FRAMES), series["temporal_error"], label=m)
    for ax, title in zip(axes, ("RMSE vs converged reference", "temporal error (frame t vs t-1)")):
        ax.axvline(JUMP, color="grey", lw=0.8, ls="--")
        ax.set_xlabel("frame")
        ax.set_title(title)
    axes[0].legend()
    fig.tight_layout()
    curves = os.path.join(folder, "eval_seq_curves.png")
    fig.savefig(curves, dpi=110)
    plt.close(fig)
    rows = [run["images"]["spatial"], run["images"]["temporal"], run["reference"]]
    frames = range(JUMP - 1, JUMP + 3)
    grid = np.concatenate([np.concatenate([r[t] for t in frames], axis=1) for r in rows], axis=0)
    jump = os.path.join(folder, "eval_seq_jump.png")
    plt.imsave(jump, np.clip(linear_to_srgb(np.clip(grid, 0, 1)), 0, 1))
    return [curves, jump]


def evaluate(folder: str, video: str | None = None, progress=None, plots: str | None = None) -> dict:
    """The eval-seq results (docs/method/temporal.md); ``video``: where to write the
    synthetic sequence's side-by-side mp4, ``plots``: the folder for ``plot``'s figures."""
    check_data(folder)
    synthetic, run = evaluate_synthetic(folder, progress)
    fr1 = evaluate_fr1(folder, progress)
    if video:
        from ..sequence.batch import write_video

        write_video(side_by_side(run), video, fps=8.0)
    if plots:
        plot(synthetic, run, plots)
    frame_s = float(statistics.median(run["frame_s"]))
    stage_s = float(statistics.median(run["stage_s"]))
    return {
        "synthetic": synthetic,
        "fr1_360": fr1,
        "temporal_stage_s": stage_s,
        "frame_s_median": frame_s,
        "temporal_stage_fraction": stage_s / frame_s,
        "settings": {
            "frames": FRAMES,
            "jump_frame": JUMP,
            "size": [320, 240],
            "spp": 16,
            "reference_spp": REFERENCE_SPP,
            "fr1_reference_spp": FR1_REFERENCE_SPP,
            "plate_spp": PLATE_SPP,
            "truth_spp": TRUTH_SPP,
            "temporal": vars(TemporalAccumulator().settings),
        },
        "timing_note": "wall times of the temporal run's frames, one run on a shared 2-core CPU",
    }
