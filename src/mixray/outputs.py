"""Outputs stage: images, buffers, compositor layers and the report, written atomically.

Every file is first written under a temporary name in the output folder and renamed into
place only after all of them were written, so a failure leaves no partial output.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager

import numpy as np

from .buffers import BUFFER_DOCS
from .capture import linear_to_srgb


def write_exr(path: str, channels: dict[str, np.ndarray]) -> None:
    """Multi-channel float EXR (ZIP). Arrays H x W or H x W x 3 / 4 (named .R .G .B .A)."""
    import OpenEXR

    flat: dict[str, np.ndarray] = {}
    for name, arr in channels.items():
        arr = np.ascontiguousarray(arr, dtype=np.float32)
        if arr.ndim == 2:
            flat[name] = arr
        else:
            for i, c in enumerate("RGBA"[: arr.shape[2]]):
                flat[f"{name}.{c}" if name else c] = np.ascontiguousarray(arr[..., i])
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, flat) as f:
        f.write(path)


def read_exr(path: str) -> dict[str, np.ndarray]:
    """Channels of an EXR as name -> H x W float32 arrays (RGB groups split by name)."""
    import OpenEXR

    with OpenEXR.File(path, separate_channels=True) as f:
        return {k: np.array(v.pixels, dtype=np.float32) for k, v in f.channels().items()}


def write_png(path: str, linear_rgb: np.ndarray) -> None:
    import imageio.v3 as iio

    iio.imwrite(path, (linear_to_srgb(linear_rgb) * 255 + 0.5).astype(np.uint8), extension=".png")


@contextmanager
def atomic_outputs(out_dir: str):
    """Yield a staging folder; on success move its files into ``out_dir``, else discard."""
    os.makedirs(out_dir, exist_ok=True)
    stage = tempfile.mkdtemp(prefix=".mixray-", dir=out_dir)
    try:
        yield stage
        for name in sorted(os.listdir(stage)):
            os.replace(os.path.join(stage, name), os.path.join(out_dir, name))
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def write_frame(frame, out_dir: str, report: dict) -> list[str]:
    """Write composite.png/.exr, buffers.exr, layers.exr, report.json and, when the frame was
    filtered, filter.exr (band in rad / m and sigma in pixels per buffer) with a PNG of the
    filter widths, into ``out_dir``."""
    names = ["composite.png", "composite.exr", "buffers.exr", "layers.exr", "report.json"]
    if frame.filter_aovs:
        names += ["filter.exr", "filter_sigma.png"]
    with atomic_outputs(out_dir) as stage:
        if frame.filter_aovs:
            write_exr(os.path.join(stage, "filter.exr"), frame.filter_aovs)
            plot_filter_widths(frame.filter_aovs, os.path.join(stage, "filter_sigma.png"))
        write_png(os.path.join(stage, "composite.png"), frame.composite)
        write_exr(os.path.join(stage, "composite.exr"), {"": frame.composite})
        write_exr(os.path.join(stage, "buffers.exr"), frame.buffers)
        write_exr(os.path.join(stage, "layers.exr"), {"virtual": frame.layers["virtual_rgba"], "matte": frame.layers["matte"]})
        report = {**report, "buffers": BUFFER_DOCS, "files": names}
        with open(os.path.join(stage, "report.json"), "w") as fh:
            json.dump(report, fh, indent=2, default=float)
    return [os.path.join(out_dir, n) for n in names]


def plot_filter_widths(aovs: dict, path: str) -> None:
    """The filter's sigma (pixels) for the direct and indirect real+virtual buffers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ["E_dir_rv", "E_ind_rv", "E_dir_v", "E_ind_v"]
    fig, ax = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.6))
    for a, k in zip(ax, keys):
        im = a.imshow(aovs[f"sigma_px_{k}"], cmap="viridis")
        a.set_title(f"filter sigma (px), {k}")
        a.axis("off")
        fig.colorbar(im, ax=a, fraction=0.035)
    fig.tight_layout()
    fig.savefig(path, dpi=72, format="png")
    plt.close(fig)
