"""Outputs stage: the composite, buffers, compositor layers, filter widths and the report,
written atomically (a failure leaves no partial output)."""

from __future__ import annotations

import json
import os

import numpy as np

from ..io.atomic import atomic_outputs
from ..io.images import write_exr, write_png
from .buffers import REGISTRY


def buffer_docs() -> dict[str, str]:
    """Per buffer of the registry, its meaning and units, for report.json."""
    return {spec.name: f"{spec.meaning} ({spec.units})" for spec in REGISTRY}


def write_frame(frame, out_dir: str, report: dict) -> list[str]:
    """Write composite.png/.exr, buffers.exr, layers.exr, report.json and, when the frame was
    filtered, filter.exr (band in rad / m and sigma in pixels per buffer) with a PNG of the
    filter widths, into ``out_dir``; returns the paths."""
    names = ["composite.png", "composite.exr", "buffers.exr", "layers.exr", "report.json"]
    if frame.filter_aovs:
        names += ["filter.exr", "filter_sigma.png"]
    with atomic_outputs(out_dir) as stage:
        if frame.filter_aovs:
            write_exr(os.path.join(stage, "filter.exr"), frame.filter_aovs)
            plot_filter_widths(frame.filter_aovs, os.path.join(stage, "filter_sigma.png"))
        write_png(os.path.join(stage, "composite.png"), frame.composite)
        write_exr(os.path.join(stage, "composite.exr"), {"": frame.composite})
        write_exr(os.path.join(stage, "buffers.exr"), frame.buffers.as_dict())
        write_exr(
            os.path.join(stage, "layers.exr"), {"virtual": frame.layers.virtual_rgba, "matte": frame.layers.matte}
        )
        report = {**report, "buffers": buffer_docs(), "files": names}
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
        im = a.imshow(np.asarray(aovs[f"sigma_px_{k}"]), cmap="viridis")
        a.set_title(f"filter sigma (px), {k}")
        a.axis("off")
        fig.colorbar(im, ax=a, fraction=0.035)
    fig.tight_layout()
    fig.savefig(path, dpi=72, format="png")
    plt.close(fig)
