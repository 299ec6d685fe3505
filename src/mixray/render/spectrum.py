"""The environment map's spectrum: spherical-harmonic power per degree, its band Be, and
whether it has a sun (a compact, very bright part the tracer and the filter treat apart)."""

from __future__ import annotations

import math

import numpy as np

from ..io.cache import disk_cached
from .environment import LUMINANCE
from .fourier import edge_weighted_band

# A sun: the texels within SUN_FRACTION of the brightest's luminance, where they hold at
# least SUN_MIN_SHARE of the map's power within at most the solid angle of a cone of
# SUN_MAX_RADIUS_DEG grown by one texel diagonal (``sun_max_solid_angle``: a map holds a
# sun no finer than its texels).
SUN_FRACTION = 0.01
SUN_MIN_SHARE = 0.1
SUN_MAX_RADIUS_DEG = 1.0


def sun_max_solid_angle(height: int, width: int) -> float:
    """The largest solid angle (sr) a sun may cover in a lat-long map of ``height`` x
    ``width`` texels: a cone of SUN_MAX_RADIUS_DEG grown by one texel's diagonal at the
    equator, since a compact sun spreads over whole texels (a 512 x 256 probe's texel is
    0.7 degrees)."""
    diagonal = math.hypot(math.pi / height, 2 * math.pi / width)
    return 2 * math.pi * (1 - math.cos(math.radians(SUN_MAX_RADIUS_DEG) + diagonal))


@disk_cached
def environment_power(radiance: np.ndarray, l_max: int = 64) -> np.ndarray:
    """Spherical-harmonic power per degree of the map's luminance, C_l = sum_m |a_lm|^2,
    l = 0..l_max (fewer where the map's rows cannot resolve them).

    Computed by an FFT over each row (the m's) and a quadrature over rows with the
    normalised associated Legendre functions, on a map box-filtered to about 2 (l_max + 1)
    rows.
    """
    from scipy.special import sph_harm_y  # here: a cached map's run needs no SciPy

    lum = radiance @ LUMINANCE
    l_max = min(l_max, lum.shape[0] // 2 - 1)  # what the map's rows can resolve
    rows = 2 * (l_max + 1)
    h, w = lum.shape
    fy, fx = max(1, h // rows), max(1, w // (2 * rows))
    lum = lum[: h // fy * fy, : w // fx * fx].reshape(h // fy, fy, w // fx, fx).mean(axis=(1, 3))
    h, w = lum.shape
    # Texels are constant over their row's band of theta: integrate Y_lm sin(theta) over each
    # band exactly enough (4 midpoints per row), or a constant map leaks power into high l.
    sub = 4
    theta = (np.arange(h * sub) + 0.5) * np.pi / (h * sub)
    weight = np.sin(theta) * (np.pi / (h * sub))
    f_m = np.fft.rfft(lum, axis=1) * (2 * np.pi / w)  # integral over phi of L e^{-i m phi}
    power = np.zeros(l_max + 1)
    for m in range(min(l_max, f_m.shape[1] - 1) + 1):
        ls = np.arange(m, l_max + 1)
        y = sph_harm_y(ls[:, None], m, theta[None, :], 0.0).real * weight  # N_lm P_l^m(cos theta)
        a_lm = y.reshape(len(ls), h, sub).sum(axis=2) @ f_m[:, m]
        power[m:] += (1 if m == 0 else 2) * np.abs(a_lm) ** 2
    if power[1:].sum() <= 1e-6 * power[0]:  # constant up to quadrature error (~1e-9 per l): no band
        power[1:] = 0.0
    return power


def power_band(power_per_degree: np.ndarray, fraction: float = 0.99) -> float:
    """Be: the ``fraction`` band (SH degree l, radians^-1) of a power spectrum C_l, l =
    0..l_max, weighted by 1 / l^2 as a shadow edge passes it into irradiance
    (``fourier.edge_weighted_band``); 0 for a constant map."""
    if not np.any(power_per_degree[1:]):
        return 0.0
    return edge_weighted_band(np.arange(power_per_degree.size), power_per_degree, fraction)


def environment_band(radiance: np.ndarray, l_max: int = 64, fraction: float = 0.99) -> float:
    """``power_band`` of a map's luminance (the per-pixel bands use the whole spectrum)."""
    return power_band(environment_power(radiance, l_max), fraction)


def detect_sun(radiance: np.ndarray) -> float | None:
    """The luminance (env units) from which a texel belongs to the map's sun, or None where
    it has none (see SUN_*).

    A sun sets the direct band near occluders while its own estimate has next to no noise
    (the tracer's table gives it a fixed number of each pixel's samples, and a compact sun's
    penumbra is about a pixel wide), so the tracer returns its part apart (E_sun_*) and the
    filter leaves it unfiltered. The threshold sits midway between two texel luminances, so
    float rounding of a texel's luminance does not move it across."""
    h, w = radiance.shape[:2]
    lum = (radiance @ LUMINANCE).ravel()
    cut = SUN_FRACTION * float(lum.max())
    inside, outside = lum >= cut, lum < cut
    if not outside.any():
        return None
    sin_theta = np.repeat(np.sin(np.pi * (np.arange(h) + 0.5) / h), w)
    solid_angle = sin_theta * (2 * np.pi / w) * (np.pi / h)  # per texel, sr
    power = lum * solid_angle
    if power[inside].sum() < SUN_MIN_SHARE * power.sum() or solid_angle[inside].sum() > sun_max_solid_angle(h, w):
        return None
    return 0.5 * (float(lum[inside].min()) + float(lum[outside].max()))
