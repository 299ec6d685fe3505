"""Spatial filtering against temporal reuse on the first K frames of eval-seq's synthetic
sequence, by region: RMSE and temporal error (as ``mixray eval-seq`` reports them) and, per
region (the glossy sphere's interior and edge, Spot's, the real surfaces), the squared
error and squared temporal error with the reference's own noise taken out (sums over the
region over the frame's pixels, so the regions add up to the whole). The command behind
docs/method/temporal.md's glossy table.

    python scripts/temporal_regions.py [K] [SETTING=VALUE ...]   # e.g. 24 lobe_lag=0.05
"""

from __future__ import annotations

import os
import sys
from dataclasses import replace

import cv2
import numpy as np

from mixray.eval import sequence_eval as se
from mixray.eval.filter_quality import corrected_rmse
from mixray.io.scene_file import load_scene
from mixray.render.pipeline import Renderer
from mixray.render.temporal import TemporalAccumulator, TemporalSettings, View

FOLDER = os.path.join(os.path.dirname(__file__), "..", "examples", "eval_seq")


def interior(ids: np.ndarray, k: int) -> np.ndarray:
    return cv2.erode((ids == k).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0


REGIONS = {
    "sphere interior": lambda i: interior(i, 2),
    "sphere edge": lambda i: (i == 2) & ~interior(i, 2),
    "spot interior": lambda i: interior(i, 1),
    "spot edge": lambda i: (i == 1) & ~interior(i, 1),
    "real": lambda i: i == 0,
}


def run(frames: int, settings: TemporalSettings) -> tuple[dict, list, list]:
    """(method -> composites, the spatial run's surfaces, its object ids) over ``frames`` frames."""
    scene = load_scene(os.path.join(FOLDER, se.SCENE_FILE))
    truth = se.TruthScene(scene)
    poses = se.camera_path()
    history = TemporalAccumulator(settings)
    images, surfaces, ids, renderer = {"spatial": [], "temporal": []}, [], [], None
    for n in range(frames):
        capture = se.synthetic_capture(truth, se.read_rgb(se.frame_path(f"{FOLDER}/synthetic", n), "plate"), poses[n])
        if renderer is None:
            renderer = Renderer(replace(scene, capture=capture))
        else:
            renderer.set_capture(capture)
        se.place_objects(renderer, n)
        spatial = renderer.render(seed=se.SEED + n)
        images["spatial"].append(spatial.composite)
        images["temporal"].append(renderer.render(seed=se.SEED + n, history=history).composite)
        cam = renderer.scene.capture
        surfaces.append(se.surface(spatial.buffers, View(cam.intrinsics, cam.cam_to_world)))
        ids.append(spatial.buffers.object_id)
    return images, surfaces, ids


def main(frames: int, settings: TemporalSettings) -> None:
    images, surfaces, ids = run(frames, settings)
    paths = [se.frame_path(f"{FOLDER}/synthetic", n) for n in range(frames)]
    ref_a = [se.read_rgb(p, "reference_a") for p in paths]
    ref_b = [se.read_rgb(p, "reference_b") for p in paths]
    ref = [(a + b) / 2 for a, b in zip(ref_a, ref_b)]
    diffs = se.frame_differences({**images, "reference": ref, "reference_a": ref_a, "reference_b": ref_b}, surfaces)
    for m in images:
        rmse = np.mean([corrected_rmse(x - r, a - b) for x, r, a, b in zip(images[m], ref, ref_a, ref_b)])
        te = np.mean(
            [corrected_rmse((d[m] - d["reference"])[v], (d["reference_a"] - d["reference_b"])[v]) for d, v in diffs]
        )
        parts = []
        for name, region in REGIONS.items():
            sq = np.mean(
                [
                    (np.sum(np.square(x - r)[region(i)]) - np.sum(np.square((a - b) / 2)[region(i)])) / i.size
                    for x, r, i, a, b in zip(images[m], ref, ids, ref_a, ref_b)
                ]
            )
            sq_t = np.mean(
                [
                    (
                        np.sum(np.square(d[m] - d["reference"])[v & region(ids[t + 1])])
                        - np.sum(np.square((d["reference_a"] - d["reference_b"]) / 2)[v & region(ids[t + 1])])
                    )
                    / v.sum()
                    for t, (d, v) in enumerate(diffs)
                ]
            )
            parts.append(f"{name} {sq:.3g} / {sq_t:.3g}")
        print(f"{m}: rmse {rmse:.5f}, temporal error {te:.5f}; squared error / temporal error: " + ", ".join(parts))


if __name__ == "__main__":
    count = int(sys.argv[1]) if len(sys.argv) > 1 and "=" not in sys.argv[1] else 8
    pairs = dict(a.split("=", 1) for a in sys.argv[1:] if "=" in a)
    main(count, TemporalSettings(**{k: float(v) for k, v in pairs.items()}))
