"""Flatland Fourier analysis of environment irradiance (supplementary Sec. 2-3).

E(x) = integral over theta of Le(theta + kappa x) H(theta - theta_occ + lambda x) f(theta, x),
theta the local angle from the normal (radians), x the position along the surface (length
units), kappa the curvature (radians per unit length), lambda = cos^2(theta_occ) / z for an
occluder edge at angle theta_occ and distance z, f the transfer:
* diffuse: the clamped cosine, max(cos theta, 0);
* glossy: a Phong lobe of exponent n about the mirror direction of a distant viewer at local
  angle theta_v(x) = theta_v - kappa x (the normal turns under a fixed view), times the
  clamped cosine: cos^n(theta - kappa x + theta_v) max(cos theta, 0).

Band limits, all by one rule (``band_limit``): the smallest frequency B holding a fraction
(99 % by default) of the non-DC power of the function's spectrum. Be from Le's harmonics
weighted as a shadow edge passes them into E (``edge_weighted_band``),
Bf from the clamped cosine, Brho from the lobe cos^n (a function of angle), the measured
bands of E from its spectrum over x. Frequencies are in radians per radian (harmonic
numbers) for angular functions and radians per unit length for E.

The band of E (docs/fourier.md): each factor is a sheared 1D function of (x, theta) whose
spectrum lies on the line Omega_x = s Omega_theta (s = kappa for Le, lambda for H, -kappa
for the lobe, 0 for the cosine); the integral over theta keeps Omega_theta = 0 of the
product, so Omega_x = (kappa - lambda) a - (kappa + lambda) c - lambda d with a, c, d the
frequencies of Le, the lobe and the cosine (H's frequency b = -(a + c + d)). The supports
give ``support_bound``:
    B_x <= |kappa - lambda| Be + lambda Bf                        (diffuse)
    B_x <= |kappa - lambda| Be + |kappa + lambda| Brho + lambda Bf   (glossy)
(the paper's eq. 17 gives 7 for the Fig. 2 set-up, its true band ~3). Our estimate,
``spectral_band``, keeps the amplitudes: the power of E at each Omega_x is the product of
the factors' harmonic powers, the step's falling as 1 / b^2, and the band is the 99.5 %
point of that spectrum.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..render.fourier import (
    N_THETA,
    band_limit,
    bf_cosine,
    brho_phong,
    clamped_cosine,
    edge_weighted_band,
    lobe_power,
    phong_lobe,
    spectral_band,
    theta_grid,
)

N_X = 1024
X_EXTENT = 128.0  # length of the observed surface (the band of its Hann window is listed by window_band)


@dataclass
class FlatlandConfig:
    kappa: float  # curvature, radians per unit length
    theta_occ: float  # occluder edge angle from the normal, radians
    z: float  # occluder distance, length units
    be: int  # highest harmonic of the random environment
    exponent: float | None = None  # Phong exponent; None = diffuse
    view: float = 0.3  # viewer's angle from the normal at x = 0 (glossy), radians
    seed: int = 0

    @property
    def lam(self) -> float:
        return float(np.cos(self.theta_occ) ** 2 / self.z)


def random_environment(be: int, seed: int):
    """Le(phi) = 1 + sum_{k<=be} a_k cos(k phi + p_k), positive, with a_be != 0 so that
    its band is set by ``be``; returns (callable, harmonic power)."""
    rng = np.random.default_rng(seed)
    k = np.arange(1, be + 1)
    amp = rng.uniform(0.2, 1.0, be)
    amp[-1] = max(amp[-1], 0.6)
    amp *= 0.9 / amp.sum()  # keeps Le > 0
    phase = rng.uniform(0, 2 * np.pi, be)

    def le(phi):
        phi = np.asarray(phi)[..., None]
        return 1.0 + np.sum(amp * np.cos(k * phi + phase), axis=-1)

    return le, (k, amp**2)


def integrand(cfg: FlatlandConfig):
    """(x grid, theta grid, Li x V (x, theta) = Le * H, transfer f(x, theta))."""
    x = (np.arange(N_X) - N_X / 2) * (X_EXTENT / N_X)
    th = theta_grid()
    xx, tt = np.meshgrid(x, th, indexing="ij")
    le, _ = random_environment(cfg.be, cfg.seed)
    li_v = le(tt + cfg.kappa * xx) * ((tt - cfg.theta_occ + cfg.lam * xx) < 0)
    transfer = clamped_cosine(tt)
    if cfg.exponent is not None:
        transfer = transfer * phong_lobe(tt - cfg.kappa * xx + cfg.view, cfg.exponent)
    return x, th, li_v, transfer


def irradiance_spectrum(cfg: FlatlandConfig):
    """E(x), and its power spectrum (frequencies in rad per unit length) under a Hann window."""
    x, th, li_v, transfer = integrand(cfg)
    e = (li_v * transfer).sum(axis=1) * (2 * np.pi / N_THETA)
    window = np.hanning(N_X)
    spec = np.fft.rfft((e - e.mean()) * window, n=4 * N_X)
    freqs = 2 * np.pi * np.fft.rfftfreq(4 * N_X, d=X_EXTENT / N_X)
    return x, e, freqs, np.abs(spec) ** 2


def window_band(fraction: float = 0.99) -> float:
    """Band of the observation window itself (what any measured band includes)."""
    spec = np.fft.rfft(np.hanning(N_X), n=4 * N_X)
    freqs = 2 * np.pi * np.fft.rfftfreq(4 * N_X, d=X_EXTENT / N_X)
    return band_limit(freqs, np.abs(spec) ** 2, fraction)


def input_bands(cfg: FlatlandConfig, fraction: float = 0.99) -> dict:
    _, (k, power) = random_environment(cfg.be, cfg.seed)
    bands = {"Be": edge_weighted_band(k, power, fraction), "Bf": bf_cosine(fraction)}
    if cfg.exponent is not None:
        bands["Brho"] = brho_phong(cfg.exponent, fraction)
    return bands


def support_bound(kappa: float, lam: float, be: float, bf: float, brho: float | None = None) -> float:
    """The band of E from the supports of the sheared spectra (docs/fourier.md); what
    eq. 17 of the supplementary computes, reported beside our estimate."""
    band = abs(kappa - lam) * be + lam * bf
    if brho is not None:
        band += abs(kappa + lam) * brho
    return float(band)


def random_environment_power(cfg: FlatlandConfig) -> np.ndarray:
    """|c_k|^2, k = 0..Be, of the random environment (cosine amplitude a_k: |c_k|^2 = a_k^2 / 4)."""
    _, (k, amp2) = random_environment(cfg.be, cfg.seed)
    return np.concatenate([[1.0], amp2 / 4])


def analyse(cfg: FlatlandConfig) -> dict:
    _, _, freqs, power = irradiance_spectrum(cfg)
    bands = input_bands(cfg)
    lobe = lobe_power(cfg.exponent) if cfg.exponent is not None else None
    return {
        "config": {**asdict(cfg), "lambda": cfg.lam},
        "input_bands": bands,
        "measured_b95": band_limit(freqs, power, 0.95),
        "measured_b99": band_limit(freqs, power, 0.99),
        "estimate": spectral_band(cfg.kappa, cfg.kappa, cfg.lam, random_environment_power(cfg), lobe),
        "support_bound": support_bound(cfg.kappa, cfg.lam, bands["Be"], bands["Bf"], bands.get("Brho")),
    }


PAPER_FIG2 = {"true_band": 3.0, "estimate": 7.0}  # supplementary Fig. 2: B*x ~ 3, eq. 17 gives 7
FIG2 = FlatlandConfig(kappa=0.5, theta_occ=np.pi / 4, z=2.0, be=4, exponent=32.0, view=0.3, seed=2)


def random_configs(n: int, seed: int = 0) -> list[FlatlandConfig]:
    """Random set-ups: curvature -1..1, occluder at -60..60 degrees and 0.5..8 away, Be 1..10,
    half diffuse, half glossy with n = 2^(1..7)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        glossy = i % 2 == 1
        out.append(
            FlatlandConfig(
                kappa=float(rng.uniform(-1, 1)),
                theta_occ=float(rng.uniform(-np.pi / 3, np.pi / 3)),
                z=float(np.exp(rng.uniform(np.log(0.5), np.log(8)))),
                be=int(rng.integers(1, 11)),
                exponent=float(2 ** rng.uniform(1, 7)) if glossy else None,
                view=float(rng.uniform(-0.6, 0.6)),
                seed=int(rng.integers(0, 2**31)),
            )
        )
    return out


def is_violation(result: dict, window: float) -> bool:
    """The estimate falls short of the measured 99 % band. The measured signal is E times
    the observation window, whose own band (``window``) widens any measured band by up to
    that much, so it is granted to the estimate."""
    return result["estimate"] + window < result["measured_b99"]


def sweep(n: int = 500, seed: int = 0, progress=None) -> dict:
    window = window_band()
    results = []
    for cfg in progress(random_configs(n, seed)) if progress else random_configs(n, seed):
        results.append(analyse(cfg))
    ratios = np.array([r["estimate"] / r["measured_b99"] for r in results])
    support = np.array([r["support_bound"] / r["measured_b99"] for r in results])
    glossy = np.array([r["config"]["exponent"] is not None for r in results])
    return {
        "n": n,
        "seed": seed,
        "window_band": window,
        "violations": int(sum(is_violation(r, window) for r in results)),
        "median_ratio": float(np.median(ratios)),
        "median_ratio_diffuse": float(np.median(ratios[~glossy])),
        "median_ratio_glossy": float(np.median(ratios[glossy])),
        "min_ratio": float(ratios.min()),
        "max_ratio": float(ratios.max()),
        "support_bound_violations": int(sum(r["support_bound"] + window < r["measured_b99"] for r in results)),
        "support_bound_median_ratio": float(np.median(support)),
        "results": results,
    }


def plot_fig2(cfg: FlatlandConfig, path: str) -> None:
    """A figure like the supplementary's Fig. 2 for ``cfg``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, th, li_v, transfer = integrand(cfg)
    res = analyse(cfg)
    fig, ax = plt.subplots(1, 4, figsize=(18, 4.2))
    ax[0].imshow((li_v * transfer).T, aspect="auto", origin="lower", extent=[x[0], x[-1], th[0], th[-1]], cmap="magma")
    ax[0].set(xlim=(-16, 16), xlabel="x", ylabel="theta (rad)", title="(a) Li x V x f (x, theta)")
    g = np.fft.fftshift(np.abs(np.fft.fft2(li_v - li_v.mean())) ** 2)
    wx = 2 * np.pi * np.fft.fftshift(np.fft.fftfreq(N_X, d=X_EXTENT / N_X))
    wt = 2 * np.pi * np.fft.fftshift(np.fft.fftfreq(N_THETA, d=2 * np.pi / N_THETA))
    ax[1].imshow(
        np.log10(g.T + 1e-12 * g.max()),
        aspect="auto",
        origin="lower",
        extent=[wx[0], wx[-1], wt[0], wt[-1]],
        cmap="viridis",
    )
    ax[1].set(xlim=(-8, 8), ylim=(-20, 20), xlabel="Omega_x", ylabel="Omega_theta", title="(b) log |G^|^2 of Li x V")
    _, (kh, p) = random_environment(cfg.be, cfg.seed)
    ax[2].stem(
        kh, p / p.max(), linefmt="C0-", markerfmt="C0o", basefmt=" ", label=f"Le (Be = {res['input_bands']['Be']:.1f})"
    )
    if cfg.exponent is not None:
        rho = np.abs(np.fft.rfft(phong_lobe(theta_grid(), cfg.exponent))) ** 2
        k = np.arange(rho.size)
        ax[2].plot(
            k[1:40],
            rho[1:40] / rho[1:].max(),
            "C1.-",
            label=f"rho, n={cfg.exponent:g} (Brho = {res['input_bands']['Brho']:.1f})",
        )
    ax[2].set(
        xlabel="Omega_theta (harmonic)", ylabel="normalised power", title="(c) 1D spectra of Le and rho", xlim=(0, 30)
    )
    ax[2].legend()
    _, _, freqs, power = irradiance_spectrum(cfg)
    keep = freqs <= 12
    ax[3].semilogy(freqs[keep], power[keep] / power[keep].max(), "k-")
    for val, style, label in (
        (res["measured_b95"], "C2--", "measured b95"),
        (res["measured_b99"], "C2-", "measured b99"),
        (res["estimate"], "C3-", "our estimate"),
        (res["support_bound"], "C4-.", "support bound"),
        (PAPER_FIG2["estimate"], "C7:", "paper eq. 17"),
    ):
        ax[3].axvline(val, color=style[:2], linestyle=style[2:] or "-", label=f"{label} {val:.2f}")
    ax[3].set(xlabel="Omega_x", ylabel="power", title="(d) spectrum of E(x)", ylim=(1e-8, 1.5))
    ax[3].legend(fontsize=8)
    fig.suptitle(
        f"kappa={cfg.kappa}, theta_occ={cfg.theta_occ:.3f}, z={cfg.z}, lambda={cfg.lam:.3f}, Be={cfg.be}, n={cfg.exponent}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_sweep(summary: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = summary["results"]
    m = np.array([r["measured_b99"] for r in res])
    e = np.array([r["estimate"] for r in res])
    g = np.array([r["config"]["exponent"] is not None for r in res])
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    ax[0].loglog(m[~g], e[~g], "C0.", label="diffuse")
    ax[0].loglog(m[g], e[g], "C1.", label="glossy")
    lim = [min(m.min(), e.min()) * 0.8, max(m.max(), e.max()) * 1.2]
    ax[0].plot(lim, lim, "k-", lw=1, label="estimate = measured b99")
    ax[0].set(
        xlabel="measured b99",
        ylabel="estimate",
        title=f"{summary['n']} random set-ups, {summary['violations']} violations",
    )
    ax[0].legend()
    ax[1].hist([e[~g] / m[~g], e[g] / m[g]], bins=40, stacked=True, label=["diffuse", "glossy"])
    ax[1].axvline(summary["median_ratio"], color="k", label=f"median {summary['median_ratio']:.2f}")
    ax[1].set(xlabel="estimate / measured b99", title="tightness")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
