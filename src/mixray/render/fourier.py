"""Fourier band rules shared by the filter's per-pixel bands and the flatland analysis.

Every band is found by one rule (``band_limit``): the smallest frequency B holding a
fraction (99 % by default) of the non-DC power of a spectrum. Angular functions are sampled
on ``theta_grid`` and their frequencies are harmonic numbers (radians per radian).
``spectral_band`` is eq. 4 of the supplementary with amplitudes: the band of the
irradiance along a surface (rad per unit length) from the harmonic powers of its factors
(docs/fourier.md).
"""

from __future__ import annotations

import numpy as np

N_THETA = 1024


def band_limit(freqs: np.ndarray, power: np.ndarray, fraction: float = 0.99) -> float:
    """Smallest B with ``fraction`` of the non-DC power at |frequency| <= B."""
    freqs, power = np.abs(np.asarray(freqs, float)), np.asarray(power, float)
    keep = freqs > 0
    freqs, power = freqs[keep], power[keep]
    if power.sum() <= 0:
        return 0.0
    order = np.argsort(freqs)
    cum = np.cumsum(power[order]) / power.sum()
    return float(freqs[order][np.searchsorted(cum, fraction - 1e-12)])


def edge_weighted_band(freqs: np.ndarray, power: np.ndarray, fraction: float = 0.99) -> float:
    """Be: the band of the environment as a moving shadow edge passes it into E.

    E's x-derivative holds lambda Le(edge) c(edge), so Le's frequency a reaches E with
    power |Le^(a)|^2 / Omega_x^2, Omega_x proportional to a: the 99 % rule is applied to
    the environment's power weighted by 1 / a^2 (docs/fourier.md). Without the weight, an
    HDR map's few bright texels put the 99 % point near the highest degree computed.
    """
    freqs = np.asarray(freqs, float)
    keep = freqs > 0
    return band_limit(freqs[keep], np.asarray(power, float)[keep] / freqs[keep] ** 2, fraction)


def angular_band(values_on_circle: np.ndarray, fraction: float = 0.99) -> float:
    """Band limit (harmonic number) of a 2 pi-periodic function sampled on N_THETA points."""
    power = harmonic_power(values_on_circle, values_on_circle.size // 2)
    return band_limit(np.arange(power.size), power, fraction)


def theta_grid() -> np.ndarray:
    return -np.pi + (np.arange(N_THETA) + 0.5) * (2 * np.pi / N_THETA)


def clamped_cosine(theta):
    return np.maximum(np.cos(theta), 0.0)


def phong_lobe(alpha, exponent):
    return np.where(np.cos(alpha) > 0, np.maximum(np.cos(alpha), 0.0) ** exponent, 0.0)


def bf_cosine(fraction: float = 0.99) -> float:
    return angular_band(clamped_cosine(theta_grid()), fraction)


def brho_phong(exponent: float, fraction: float = 0.99) -> float:
    return angular_band(phong_lobe(theta_grid(), exponent), fraction)


ESTIMATE_FRACTION = 0.995  # above the 99 % rule: an incoherent sum is only an expectation over phases
COSINE_HARMONICS = 32
LOBE_HARMONICS = 48


def two_sided(one_sided: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Harmonic numbers -K..K and powers of a real function from its powers |c_k|^2, k = 0..K."""
    p = np.asarray(one_sided, float)
    k = np.arange(-(p.size - 1), p.size)
    return k, p[np.abs(k)]


def harmonic_power(values_on_circle: np.ndarray, k_max: int) -> np.ndarray:
    """|c_k|^2, k = 0..k_max, of a function sampled on ``theta_grid`` (c_k: its Fourier
    series coefficients, f = sum_k c_k e^{ik theta})."""
    c = np.fft.rfft(values_on_circle) / values_on_circle.size
    return np.abs(c[: k_max + 1]) ** 2


def cosine_power() -> np.ndarray:
    return harmonic_power(clamped_cosine(theta_grid()), COSINE_HARMONICS)


def lobe_power(exponent: float) -> np.ndarray:
    return harmonic_power(phong_lobe(theta_grid(), exponent), LOBE_HARMONICS)


def step_power(b: np.ndarray) -> np.ndarray:
    """|h_b|^2 of the visibility step as a 2 pi-periodic function (a half-circle square
    wave, |h_b| = 1 / (pi b); its even harmonics, zero for exactly half a circle, are kept
    at the same envelope so that any occluded fraction is covered); 1/4 at b = 0."""
    return np.where(b == 0, 0.25, 1.0 / (np.pi * np.maximum(np.abs(b), 1)) ** 2)


def spectral_band(
    kappa_env: float,
    kappa_lobe: float,
    lam: float,
    env_power: np.ndarray,
    lobe: np.ndarray | None = None,
    fraction: float = ESTIMATE_FRACTION,
) -> float:
    """Our estimate of the band of E (rad per unit length): eq. 4 with amplitudes.

    ``env_power``: |c_k|^2, k = 0..K, of the environment (unit DC); ``lobe``: the lobe's
    (``lobe_power``), None for diffuse; ``kappa_env`` / ``kappa_lobe``: the slopes of Le's
    and the lobe's lines (the curvature; in 3D the lobe's adds 1 / camera distance). The
    terms (a, c, d) add in power (the environment's phases are unknown) at
    Omega = (kappa_env - lambda) a - (kappa_lobe + lambda) c - lambda d, each weighted by
    the step's |h_b|^2 at b = a + c + d; the band is the ``fraction`` point of that spectrum.
    """
    a, pa = two_sided(env_power)
    d, pd = two_sided(cosine_power())
    c, pc = two_sided(lobe) if lobe is not None else (np.zeros(1, int), np.ones(1))
    A, C, D = (v.reshape(s) for v, s in ((a, (-1, 1, 1)), (c, (1, -1, 1)), (d, (1, 1, -1))))
    power = pa.reshape(-1, 1, 1) * pc.reshape(1, -1, 1) * pd.reshape(1, 1, -1) * step_power(A + C + D)
    omega = (kappa_env - lam) * A - (kappa_lobe + lam) * C - lam * D
    return band_limit(omega.ravel(), power.ravel(), fraction)
