"""Accumulation on a still scene: the mean of the tracer's buffers over frames of new seeds,
filtered with a width that narrows as the samples add up, so the image keeps improving and
converges to the tracer's own answer without blur.

The rule is the filter stage's (``render.filtering.accumulation``): after ``n`` frames the
filter's Gaussian is sigma_n = sigma_1 n^(-1/4) (its width factor c in sigma = c / Omega
scaled so), so at convergence nothing is blurred.
"""

from __future__ import annotations

import copy
from dataclasses import fields, replace

import numpy as np

from ..render.buffers import SPECS, Buffers
from ..render.composite import composite
from ..render.filtering.accumulation import narrowed_sigma

_VIRTUAL_ONLY = {"E_sun_v", "L_glossy_expected", "k_V", "phong_exponent", "position_v", "normal_v"}


def accumulated_width_factor(width_factor: float, n_frames: int) -> float:
    """The filter's width factor c (sigma = c / Omega) after ``n_frames`` frames of equal
    samples: the filter stage's rule (``filtering.accumulation.narrowed_sigma``) at n_frames
    times the samples the width was set at."""
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    return float(narrowed_sigma(float(width_factor), float(n_frames), 1.0))


def _weight_kind(name: str) -> str | None:
    """Which fraction of a pixel's samples a buffer is the mean over: "real" (M), "virtual" (1 - M) or None (all)."""
    kind = SPECS[name].kind
    if kind is None and name in _VIRTUAL_ONLY:
        kind = "virtual"
    if kind is None and name in ("E_sun_r", "E_sun_rv"):
        kind = "real"
    return kind


class Accumulator:
    """Running combination of numpy ``Buffers`` of one still scene: per-kind buffers are
    means weighted by the pixel's share of that kind (M real, 1 - M virtual), ``*_min`` /
    ``*_max`` buffers and ``object_id`` take the minimum / maximum, the rest plain means."""

    def __init__(self):
        self.n = 0
        self._sums: dict[str, np.ndarray] = {}
        self._weights: dict[str, np.ndarray] = {}
        self._first: Buffers | None = None

    def add(self, buffers: Buffers) -> None:
        m = np.asarray(buffers.M, np.float32)
        shares = {"real": m, "virtual": 1.0 - m, None: np.ones_like(m)}
        for f in fields(buffers):
            value = getattr(buffers, f.name)
            if value is None:
                continue
            value = np.asarray(value)
            name = f.name
            if name == "object_id" or name.endswith("_max"):
                self._sums[name] = value if self.n == 0 else np.maximum(self._sums[name], value)
            elif name.endswith("_min"):
                self._sums[name] = value if self.n == 0 else np.minimum(self._sums[name], value)
            else:
                w = shares[_weight_kind(name)]
                w = w[..., None] if value.ndim > w.ndim else w
                self._sums[name] = self._sums.get(name, 0.0) + w * value
                self._weights[name] = self._weights.get(name, 0.0) + w
        self._first = self._first or buffers
        self.n += 1

    def mean(self) -> Buffers:
        """The combined buffers (float32; a kind's mean is 0 where no frame held that kind)."""
        out = {}
        for name, total in self._sums.items():
            if name in self._weights:
                w = self._weights[name]
                total = np.where(w > 0, total / np.maximum(w, 1e-30), 0.0)
            out[name] = total.astype(getattr(self._first, name).dtype)
        return replace(self._first, **out)


def accumulated_frame(renderer, acc: Accumulator) -> tuple[np.ndarray, Buffers, dict]:
    """(composite H x W x 3 camera units, filtered buffers, filter AOVs) of the accumulated
    buffers, filtered by ``renderer``'s filter with the width factor of ``acc.n`` frames."""
    mean = acc.mean()
    narrowed = copy.copy(renderer.filter)
    narrowed.settings = replace(
        renderer.filter.settings, width_factor=accumulated_width_factor(renderer.filter.settings.width_factor, acc.n)
    )
    smoothed, aovs = narrowed(mean)
    filtered = replace(mean, **smoothed)
    image, _ = composite(filtered, renderer.scene.capture.color, renderer.exposure)
    return image, filtered, aovs
