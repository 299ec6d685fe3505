"""Outputs stage: the composite, buffers, compositor layers, filter widths and the report,
written atomically (a failure leaves no partial output), only those asked for."""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..io.atomic import atomic_outputs
from ..io.images import write_exr, write_png
from .buffers import REGISTRY

# Every file a frame can write, in the order they are written (name order decides nothing:
# atomic_outputs moves them in together).
ALL_OUTPUTS = (
    "composite.png",
    "composite.exr",
    "layers.exr",
    "report.json",
    "buffers.exr",
    "filter.exr",
    "filter_sigma.png",
)
# What ``mixray render`` writes unless told: the picture, its linear values, the layers a
# compositor rebuilds it from, and the settings and timings; the tracer's buffers and the
# filter's diagnostics (the slow ones to write) only on request.
DEFAULT_OUTPUTS = ("composite.png", "composite.exr", "layers.exr", "report.json")
FILTER_OUTPUTS = ("filter.exr", "filter_sigma.png")  # only a filtered frame has them


def parse_outputs(text: str) -> tuple[str, ...]:
    """``--outputs``: comma-separated names of ALL_OUTPUTS, or "all" / "default"; a
    ValueError naming the first unknown name."""
    names: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        group = {"all": ALL_OUTPUTS, "default": DEFAULT_OUTPUTS}.get(part, (part,))
        for name in group:
            if name not in ALL_OUTPUTS:
                raise ValueError(f"unknown output {name!r}; choose from {list(ALL_OUTPUTS)}, 'all' or 'default'")
            if name not in names:
                names.append(name)
    if not names:
        raise ValueError("name at least one output")
    return tuple(n for n in ALL_OUTPUTS if n in names)


def buffer_docs() -> dict[str, str]:
    """Per buffer of the registry, its meaning and units, for report.json."""
    return {spec.name: f"{spec.meaning} ({spec.units})" for spec in REGISTRY}


def write_frame(frame, out_dir: str, report: dict, outputs=ALL_OUTPUTS) -> list[str]:
    """Write the files ``outputs`` names (of ALL_OUTPUTS: composite.png/.exr, layers.exr,
    report.json, buffers.exr and, when the frame was filtered, filter.exr (band in rad / m
    and sigma in pixels per buffer) with a PNG of the filter widths) into ``out_dir``;
    returns the paths."""
    names = [n for n in ALL_OUTPUTS if n in outputs and (frame.filter_aovs or n not in FILTER_OUTPUTS)]
    writers = {
        "composite.png": lambda p: write_png(p, frame.composite),
        "composite.exr": lambda p: write_exr(p, {"": frame.composite}),
        "layers.exr": lambda p: write_exr(p, {"virtual": frame.layers.virtual_rgba, "matte": frame.layers.matte}),
        "report.json": lambda p: _write_report(p, {**report, "buffers": buffer_docs(), "files": names}),
        "buffers.exr": lambda p: write_exr(p, frame.buffers.as_dict()),
        "filter.exr": lambda p: write_exr(p, frame.filter_aovs),
        "filter_sigma.png": lambda p: plot_filter_widths(frame.filter_aovs, p),
    }
    with atomic_outputs(out_dir) as stage:
        # The image encoders release the GIL: the files are written two at a time. The plot
        # stays on this thread (Matplotlib is not thread-safe).
        with ThreadPoolExecutor(max_workers=2) as pool:
            jobs = [pool.submit(writers[n], os.path.join(stage, n)) for n in names if n != "filter_sigma.png"]
            if "filter_sigma.png" in names:
                writers["filter_sigma.png"](os.path.join(stage, "filter_sigma.png"))
            for job in jobs:
                job.result()  # a failed write raises here, before the outputs are moved into place
    return [os.path.join(out_dir, n) for n in names]


def _write_report(path: str, report: dict) -> None:
    with open(path, "w") as fh:
        json.dump(report, fh, indent=2, default=float)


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
