"""The accumulation rule of a still scene: the filter narrows as sigma_1 n^(-1/4) (the filter
stage's rule, ``filtering.accumulation``), and the
buffers combine as per-kind means (a kind's samples only), minima and maxima."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

import mixray
from mixray.view.accumulate import Accumulator, accumulated_frame, accumulated_width_factor


def test_width_factor_follows_the_filter_stage_rule():
    """16^(1/4) = 2 exactly: 16 frames halve the width; it falls monotonically towards 0."""
    assert accumulated_width_factor(5.0, 1) == 5.0
    assert abs(accumulated_width_factor(5.0, 16) - 2.5) < 1e-12
    widths = [accumulated_width_factor(5.0, n) for n in (1, 2, 4, 16, 256, 10**8)]
    assert all(a > b for a, b in zip(widths, widths[1:])) and abs(widths[-1] - 0.05) < 1e-12


def test_buffers_combine_per_kind(card_scene):
    """Two frames of one pixel row: where the first frame saw only the real plate (M = 1) its
    E_dir_v (0 by definition) takes no part, so the mean is the second frame's value; real
    buffers weigh by M; minimum distances and maximum slopes take the extreme."""
    frame = mixray.Renderer(mixray.load_scene(card_scene)).render(seed=0, filtered=False)
    a, b = frame.buffers, frame.buffers
    shape = a.M.shape
    a = replace(
        a,
        M=np.ones(shape, np.float32),
        E_dir_v=np.zeros((*shape, 3), np.float32),
        E_dir_r=np.full((*shape, 3), 2.0, np.float32),
        dist_dir_min=np.full(shape, 3.0, np.float32),
    )
    b = replace(
        b,
        M=np.full(shape, 0.5, np.float32),
        E_dir_v=np.full((*shape, 3), 4.0, np.float32),
        E_dir_r=np.full((*shape, 3), 8.0, np.float32),
        dist_dir_min=np.full(shape, 1.0, np.float32),
    )
    acc = Accumulator()
    acc.add(a)
    acc.add(b)
    mean = acc.mean()
    assert acc.n == 2
    np.testing.assert_allclose(mean.E_dir_v, 4.0, rtol=1e-6)
    np.testing.assert_allclose(mean.E_dir_r, (1.0 * 2.0 + 0.5 * 8.0) / 1.5, rtol=1e-6)
    np.testing.assert_allclose(mean.M, 0.75, rtol=1e-6)
    assert np.all(mean.dist_dir_min == 1.0)


def test_accumulated_filter_is_narrower_by_the_rule(card_scene):
    """Sigma is linear in the width factor, so 16 times the frames halve it wherever it is not
    clipped at the filter's largest radius. The card's plate is smooth and evenly lit (low
    bands, wide sigmas): the same buffers counted as 2^18 and 2^22 frames (identical frames
    leave the mean as it is) bring E_ind_rv's sigma below the clip."""
    renderer = mixray.Renderer(mixray.load_scene(card_scene))
    buffers = renderer.render(seed=0, filtered=False).buffers
    sigmas = []
    for n in (2**18, 2**22):
        acc = Accumulator()
        acc.add(buffers)
        acc.n = n
        sigmas.append(accumulated_frame(renderer, acc)[2]["sigma_px_E_ind_rv"])
    settings = renderer.filter.settings
    free = sigmas[0] < 0.999 * settings.max_radius_px / settings.radius_in_sigmas
    assert free.sum() > 100
    np.testing.assert_allclose(sigmas[1][free], 0.5 * sigmas[0][free], rtol=1e-5)
