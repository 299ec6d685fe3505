"""How the filter narrows as samples accumulate (a sequence's temporal history, a still
scene's progressive accumulation in the viewer).

The filter's width sigma comes from the Fourier band (``bands``, sigma = c / Omega), set at
the sample count of one frame (``FilterSettings.calibrated_spp``, 16). With N effective
samples per pixel the noise left after a Gaussian of width sigma falls as 1 / (N sigma^2)
(2-D) while its bias on a smooth signal grows as sigma^2 (squared: sigma^4), so the width
that minimises their sum scales as N^(-1/6), the asymptotically optimal rate of 2-D kernel
smoothing. The rule:

    sigma(N) = sigma_band * min(1, (N0 / N) ** (1 / 6)),  N0 = calibrated_spp,

never wider than the band allows (N <= N0 keeps sigma_band) and tending to 0 as N grows:
a converged answer is not blurred.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

NARROWING_EXPONENT = 1.0 / 6.0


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
