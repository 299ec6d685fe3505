"""How the filter narrows as samples accumulate (a sequence's temporal history, a still
scene's progressive accumulation in the viewer).

The filter's width sigma comes from the Fourier band (``bands``, sigma = c / Omega) at the
sample count of one frame (``FilterSettings.calibrated_spp``, 16). With N effective samples
per pixel, the noise a Gaussian of width sigma leaves falls as 1 / (N sigma^2) (2-D) and its
bias where the band estimate is short grows as sigma^2. The rule:

    sigma(N) = sigma_band * min(1, (N0 / N) ** (1 / 4)),  N0 = calibrated_spp,

so the squared bias falls as 1 / N (as an unfiltered pixel's variance) and the noise
variance left as 1 / sqrt(N): both fall, the width is never wider than the band allows
(N <= N0 keeps sigma_band), and it tends to 0 as N grows: a converged answer is not blurred.
The exponent is measured (docs/method/temporal.md): 1/6 (the asymptotic optimum of 2-D kernel
smoothing for a fixed bias constant) left more bias on curved virtual surfaces, 1/2 (the
one-frame noise level kept) stops the noise falling until the kernel is a pixel wide.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

NARROWING_EXPONENT = 0.25


def narrowed_sigma(sigma, spp, calibrated_spp: float = 16.0, exponent: float = NARROWING_EXPONENT):
    """The filter width (same units as ``sigma``: pixels or metres) for ``spp`` effective
    samples per pixel, from the band's width ``sigma`` at ``calibrated_spp`` samples; NumPy
    or Dr.Jit arrays (or numbers), element-wise."""
    if isinstance(sigma, (np.ndarray, float, int)) and isinstance(spp, (np.ndarray, float, int)):
        return sigma * np.minimum(1.0, (calibrated_spp / np.maximum(spp, 1e-30)) ** exponent)
    return sigma * dr.minimum(1.0, dr.power(calibrated_spp / dr.maximum(spp, 1e-30), exponent))


def narrow_sigmas(sigmas: dict, spp: dict, to_device, calibrated_spp: float) -> dict:
    """``narrowed_sigma`` per buffer of ``sigmas`` (Dr.Jit, pixels) that ``spp`` gives
    effective samples for (H x W NumPy, converted by ``to_device``); buffers that shared a
    sigma array and a sample-count array still share the result (one kernel in the passes)."""
    done: dict[tuple[int, int], object] = {}
    out = dict(sigmas)
    for k, sigma in sigmas.items():
        if k in spp:
            key = (id(sigma), id(spp[k]))
            if key not in done:
                done[key] = narrowed_sigma(sigma, to_device(spp[k]), calibrated_spp)
            out[k] = done[key]
    return out
