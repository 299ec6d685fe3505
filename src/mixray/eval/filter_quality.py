"""``mixray eval-filter``: the filter's quality and speed against our own converged answer.

Per scene, every image is the composite (camera units) of the same tracer and table:
* reference: the buffers accumulated over ``reference_spp / 16`` unfiltered 16-spp frames
  (independent seeds), then composited;
* unfiltered16 / filtered16: one 16-spp frame (seed 0) without / with the filter;
* oidn16: Intel Open Image Denoise on unfiltered16 with albedo (L_cam on real pixels, k_V on
  virtual ones) and normal auxiliary images;
* unfiltered1024: likewise over 64 further frames.
RMSE is over all pixels and channels. The reference's own noise (its RMSE to the truth is
rmse_unfiltered16 / sqrt(frames)) is reported; RMSEs are not corrected for it.
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import replace

import numpy as np

from ..io.images import linear_to_srgb
from ..render.buffers import IRRADIANCE_BUFFERS
from ..render.composite import composite
from ..render.pipeline import Renderer
from ..timing import stage_timer

AVERAGED = IRRADIANCE_BUFFERS + ("M", "k_V")


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    """Root mean square difference over all pixels and channels."""
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - b) ** 2)))


def corrected_rmse(diff: np.ndarray, noise: np.ndarray) -> float:
    """RMSE of ``diff`` against a noise-free reference: its mean square less the reference
    noise's, estimated as ((half_a - half_b) / 2)^2 of two independent halves (``noise``)."""
    return float(np.sqrt(max(np.mean(np.square(diff, dtype=np.float64)) - np.mean(np.square(noise / 2.0)), 0.0)))


def mean_frames(renderer: Renderer, seeds, progress=None, **options) -> tuple[np.ndarray, dict]:
    """Composite of the buffers accumulated over unfiltered 16-spp frames (what a render
    with 16 x len(seeds) spp computes: samples are averaged in the buffers, then composited,
    never composites averaged, whose ratios E_rv / E_r would keep the 16-spp ratio bias);
    ``options``: further ``Renderer.render`` arguments (``secondary``, ``cull``)."""
    acc, last = None, None
    seeds = list(seeds)
    for s in progress(seeds) if progress else seeds:
        last = renderer.render(seed=s, filtered=False, **options).buffers
        if acc is None:
            acc = {k: getattr(last, k).astype(np.float64) for k in AVERAGED}
        else:
            for k in AVERAGED:
                acc[k] += getattr(last, k)
    mean = replace(last, **{k: (v / len(seeds)).astype(np.float32) for k, v in acc.items()})
    return composite(mean, renderer.scene.capture.color, renderer.exposure)[0], mean


def oidn_denoise(color: np.ndarray, frame, scene) -> np.ndarray:
    """OIDN on ``color`` (the unfiltered composite) with albedo and normal auxiliary images
    from the frame's buffers (the plate on real pixels, k_V on virtual ones)."""
    from .peers import oidn

    m = frame.buffers.M[..., None]
    albedo = np.clip(m * scene.capture.color + (1 - m) * frame.buffers.k_V, 0, 1).astype(np.float32)
    return oidn(color, albedo, frame.buffers.normal)


def evaluate_scene(scene, reference_spp: int = 4096, repeats: int = 5, progress=None, seeds=(0,)) -> dict:
    """eval-filter's record for one scene (module docstring): the 16-spp frames at the first
    of ``seeds``; with more seeds, per seed the filtered frame's RMSE and its ratio to
    unfiltered 1024 spp (then drawn from seeds 100-163, apart from the seeds evaluated)."""
    renderer = Renderer(scene)
    seeds = list(seeds)
    n_ref = max(1, reference_spp // 16)
    ref, ref_buf = mean_frames(renderer, range(1000, 1000 + n_ref), progress)
    # Silhouette pixels: 4 anti-aliasing samples give M in steps of 1/4, an edge noise no
    # irradiance filter touches; reported apart so that the filter's share is visible.
    silhouette = (ref_buf.M > 0) & (ref_buf.M < 1)
    u1024_seeds = range(100, 164) if any(1 <= s < 65 for s in seeds) else range(1, 65)
    u1024, _ = mean_frames(renderer, u1024_seeds, progress)
    frame = renderer.render(seed=seeds[0], filtered=True)
    # The unfiltered composite of the very samples the filter saw.
    unfiltered = composite(frame.buffers, scene.capture.color, frame.exposure)[0]
    oidn = oidn_denoise(unfiltered, frame, scene)

    # Timings, warm, in this run: the filter stage alone, on the tracer's buffers as the
    # pipeline hands them over (Dr.Jit arrays: the same seed traces the same buffers), and
    # OIDN on the same image, alternating.
    device_buffers = renderer.trace(renderer.trace_settings(seed=seeds[0]))
    filter_times, oidn_times = [], []
    renderer.filter(device_buffers)
    oidn_denoise(unfiltered, frame, scene)
    for _ in range(repeats):
        t: dict = {}
        with stage_timer(t, "filter"):
            renderer.filter(device_buffers)
        filter_times.append(t["filter"])
        t0 = time.perf_counter()
        oidn_denoise(unfiltered, frame, scene)
        oidn_times.append(time.perf_counter() - t0)

    r_u16, r_f16, r_u1024 = rmse(unfiltered, ref), rmse(frame.composite, ref), rmse(u1024, ref)
    per_buffer = {
        k: {
            "rmse_unfiltered16": rmse(getattr(frame.buffers, k), getattr(ref_buf, k)),
            "rmse_filtered16": rmse(getattr(frame.filtered, k), getattr(ref_buf, k)),
        }
        for k in IRRADIANCE_BUFFERS
    }
    result = {
        "seed": seeds[0],
        "rmse_unfiltered16": r_u16,
        "rmse_filtered16": r_f16,
        "rmse_oidn16": rmse(oidn, ref),
        "rmse_unfiltered1024": r_u1024,
        "unfiltered1024_seeds": [u1024_seeds.start, u1024_seeds.stop - 1],
        "equal_quality_spp": 16 * (r_u16 / r_f16) ** 2,
        "silhouette_fraction": float(silhouette.mean()),
        "without_silhouettes": {
            name: rmse(img[~silhouette], ref[~silhouette])
            for name, img in (
                ("rmse_unfiltered16", unfiltered),
                ("rmse_filtered16", frame.composite),
                ("rmse_oidn16", oidn),
                ("rmse_unfiltered1024", u1024),
            )
        },
        "reference_spp": 16 * n_ref,
        "reference_noise_rmse": r_u16 / np.sqrt(n_ref),
        "filter_s_median": statistics.median(filter_times),
        "oidn_s_median": statistics.median(oidn_times),
        "per_buffer": per_buffer,
        "environment_band": renderer.env_band,
        "images": {"reference": ref, "unfiltered16": unfiltered, "filtered16": frame.composite, "oidn16": oidn},
    }
    if len(seeds) > 1:
        per_seed = [{"seed": seeds[0], "rmse_filtered16": r_f16}]
        per_seed += [
            {"seed": s, "rmse_filtered16": rmse(renderer.render(seed=s, filtered=True).composite, ref)}
            for s in seeds[1:]
        ]
        for r in per_seed:
            r["ratio_to_unfiltered1024"] = r["rmse_filtered16"] / r_u1024
        result["per_seed"] = per_seed
        result["ratio_to_unfiltered1024_mean"] = float(np.mean([r["ratio_to_unfiltered1024"] for r in per_seed]))
    return result


def save_panels(name: str, images: dict, out_dir: str) -> str:
    """Side-by-side PNG: reference, unfiltered, ours, OIDN, and our error map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ["reference", "unfiltered16", "filtered16", "oidn16"]
    fig, ax = plt.subplots(1, 5, figsize=(25, 4.4))
    for a, k in zip(ax, keys):
        a.imshow(linear_to_srgb(images[k]))
        a.set_title(f"{k}" + ("" if k == "reference" else f"  rmse {rmse(images[k], images['reference']):.4f}"))
        a.axis("off")
    err = np.sqrt(np.mean((images["filtered16"] - images["reference"]) ** 2, axis=-1))
    im = ax[4].imshow(err, cmap="inferno", vmax=np.percentile(err, 99.5))
    ax[4].set_title("|filtered16 - reference|")
    ax[4].axis("off")
    fig.colorbar(im, ax=ax[4], fraction=0.035)
    fig.suptitle(name)
    fig.tight_layout()
    path = os.path.join(out_dir, f"eval_filter_{name}.png")
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path
