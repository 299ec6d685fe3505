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

import statistics
import time

import numpy as np

from .composite import composite
from .pipeline import Renderer, timed

IRRADIANCE = ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv", "E_dir_v", "E_ind_v", "L_glossy")


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - b) ** 2)))


AVERAGED = IRRADIANCE + ("M", "k_V")


def mean_frames(renderer: Renderer, seeds, progress=None) -> tuple[np.ndarray, dict]:
    """Composite of the buffers accumulated over unfiltered 16-spp frames (what a render
    with 16 x len(seeds) spp computes: samples are averaged in the buffers, then composited,
    never composites averaged, whose ratios E_rv / E_r would keep the 16-spp ratio bias)."""
    acc = None
    seeds = list(seeds)
    for s in (progress(seeds) if progress else seeds):
        b = renderer.render(seed=s, filtered=False).buffers
        if acc is None:
            acc = {k: b[k].astype(np.float64) for k in AVERAGED}
        else:
            for k in AVERAGED:
                acc[k] += b[k]
    mean = {k: (v / len(seeds)).astype(np.float32) for k, v in acc.items()}
    return composite(mean, renderer.scene.capture.color, renderer.exposure)["composite"], mean


def oidn_denoise(color: np.ndarray, frame, scene) -> np.ndarray:
    """OIDN on ``color`` (the unfiltered composite) with albedo and normal auxiliary images."""
    import pyoidn

    m = frame.buffers["M"][..., None]
    albedo = np.clip(m * scene.capture.color + (1 - m) * frame.buffers["k_V"], 0, 1).astype(np.float32)
    normal = frame.buffers["normal"].astype(np.float32)
    return pyoidn.denoise(np.ascontiguousarray(color, np.float32), albedo, normal, hdr=True, clean_aux=True)


def evaluate_scene(scene, reference_spp: int = 4096, repeats: int = 5, progress=None) -> dict:
    renderer = Renderer(scene)
    n_ref = max(1, reference_spp // 16)
    ref, ref_buf = mean_frames(renderer, range(1000, 1000 + n_ref), progress)
    # Silhouette pixels: 4 anti-aliasing samples give M in steps of 1/4, an edge noise no
    # irradiance filter touches; reported apart so that the filter's share is visible.
    silhouette = (ref_buf["M"] > 0) & (ref_buf["M"] < 1)
    u1024, _ = mean_frames(renderer, range(1, 65), progress)
    frame = renderer.render(seed=0, filtered=True)
    # The unfiltered composite of the very samples the filter saw.
    unfiltered = composite(frame.buffers, scene.capture.color, frame.exposure)["composite"]
    oidn = oidn_denoise(unfiltered, frame, scene)

    # Timings, warm, in this run: the filter stage alone, on the tracer's buffers as the
    # pipeline hands them over (Dr.Jit arrays: the same seed traces the same buffers), and
    # OIDN on the same image.
    device_buffers = renderer.trace(renderer.trace_settings(seed=0))

    def run_filter():
        renderer.filter_buffers(device_buffers)

    filter_times, oidn_times = [], []
    run_filter()
    oidn_denoise(unfiltered, frame, scene)
    for _ in range(repeats):
        t: dict = {}
        with timed(t, "f"):
            run_filter()
        filter_times.append(t["f"])
        t0 = time.perf_counter()
        oidn_denoise(unfiltered, frame, scene)
        oidn_times.append(time.perf_counter() - t0)

    r_u16, r_f16 = rmse(unfiltered, ref), rmse(frame.composite, ref)
    per_buffer = {k: {"rmse_unfiltered16": rmse(frame.buffers[k], ref_buf[k]),
                      "rmse_filtered16": rmse(frame.filtered[k], ref_buf[k])} for k in IRRADIANCE}
    return {
        "rmse_unfiltered16": r_u16, "rmse_filtered16": r_f16, "rmse_oidn16": rmse(oidn, ref),
        "rmse_unfiltered1024": rmse(u1024, ref),
        "equal_quality_spp": 16 * (r_u16 / r_f16) ** 2,
        "silhouette_fraction": float(silhouette.mean()),
        "without_silhouettes": {name: rmse(img[~silhouette], ref[~silhouette]) for name, img in
                                (("rmse_unfiltered16", unfiltered), ("rmse_filtered16", frame.composite),
                                 ("rmse_oidn16", oidn), ("rmse_unfiltered1024", u1024))},
        "reference_spp": 16 * n_ref, "reference_noise_rmse": r_u16 / np.sqrt(n_ref),
        "filter_s_median": statistics.median(filter_times), "oidn_s_median": statistics.median(oidn_times),
        "per_buffer": per_buffer, "environment_band": renderer.env_band,
        "images": {"reference": ref, "unfiltered16": unfiltered, "filtered16": frame.composite, "oidn16": oidn},
    }


def save_panels(name: str, images: dict, out_dir: str) -> str:
    """Side-by-side PNG: reference, unfiltered, ours, OIDN, and our error map."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .capture import linear_to_srgb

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
