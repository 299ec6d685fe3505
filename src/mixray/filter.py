"""Bandwidth + filter stage: the Fourier-derived axis-aligned filter.

What is filtered (``BUFFER_BANDS``): E_dir_r, E_dir_rv, E_ind_r, E_ind_rv on real surfaces,
E_dir_v, E_ind_v, L_glossy on virtual ones. Each real pair shares one kernel, the narrower
of its two bands, so that the matte E_rv / E_r keeps the correlation of its shared samples
(filtering the virtual objects' effect dE = E_r - E_rv on its own band instead measured
the same: sun 0.0103 vs 0.0102, desk 0.0057 vs 0.0057, glossy 0.0062 vs 0.0061).

A sun is kept apart. Where the map has one (``bright_threshold``: the texels within 1 % of
the brightest's luminance, holding >= 10 % of its power within a cone of 1 degree), the
tracer's table gives it whole strata of each pixel's samples (``envmap.EnvSampler.table``)
and returns its part of the direct estimates apart (E_sun_*). That part is left unfiltered
and E_dir - E_sun is filtered on the rest's band and demodulator: with whole strata an
unoccluded pixel's sun samples all agree, and a compact sun's penumbra is about a pixel,
while its Be (61 for quarry_01's 7 texels, at the l_max = 64 cap) set the direct band, so
the rest's noise was kept in every shadow. Sun scene, composite RMSE over 3 seeds: one
buffer 0.00723; the sun on its own band 0.00648 (band x3: 0.00619); with whole strata
0.00652, band x3 / x5 / x15 / x100 0.00609 / 0.00599 / 0.00591 / 0.00590; unfiltered 0.00590
(0.00580 against a reference rendered with the new table). The rest's band x0.5 / x2 measured
0.00581 / 0.00608.

Per pixel and per quantity, the band along the surface (radians per metre) follows from
the flatland analysis (docs/fourier.md), with
* kappa: the curvature of the visible surface from the normal buffer (rad / m);
* lambda = max over the pixel's rays that hit of cos^2(theta) / z (the tracer's
  ``lambda_*_max``: real occluders for E_r, all for the others; 1 / z_min, i.e. cos^2 = 1,
  measured 3 % worse on the demo), 1 / z_min for the glossy buffer; 0 = unoccluded;
* direct: ``DirectBand``, the spectral estimate (eq. 4 with amplitudes) with the map's
  spherical-harmonic power standing for Le, tabulated once per map; for the HDR maps it is
  within 10 % of the support bound (|kappa| + lambda) Be + lambda Bf, Be the edge-weighted
  band (7 for brown_photostudio_06, 3 kloofendal_overcast, 17 studio_small_08, 59
  quarry_01's sun); unoccluded: |kappa| times the cosine-filtered map's band;
* indirect: (|kappa| + 2 lambda) Bf (the bounce radiance seen through the cosine);
* glossy: (|kappa| + lambda) Be + (|kappa| + lambda + 1 / d_cam) Brho + lambda Bf, with
  Brho(n) from the Phong exponent (flatland.brho_phong); the sign of kappa relative to the
  occluder is unknown per pixel, so |kappa - lambda| is bounded by |kappa| + lambda.

Demodulation: the direct buffers are filtered as E / D(n), D the environment table's
irradiance on an unoccluded surface of normal n (``envmap.IrradianceMap``, the expectation
of the tracer's direct estimator there), and multiplied by the centre's D afterwards. What
is left is the occluders' effect, which a neighbour's turned normal (depth-sensor
quantisation steps, a curved virtual surface) no longer changes; without it those steps
printed as stripes through the filtered shadows. Measured with the rest as before: sun
0.0100 -> 0.0086, desk 0.0054 -> 0.0054; with the direct normal kernel dropped as well
(below), sun 0.0080, desk 0.0052. L_glossy likewise, at first by G(r), the lobe-filtered
environment along the mirror direction: the environment's reflection is taken out, its
occlusion and the reflected real scene are left; glossy 0.00573 -> 0.00495 (its normal
kernel kept: k = 0.5 / 0.7 / 1.5 measured 0.00506 / 0.00495 / 0.00547). Its sampling noise
is then cancelled by a control variate, the same samples unoccluded
(``glossy_control_variate``, docs/fourier.md): glossy 0.00481 -> 0.00451. Since then
L_glossy's environment part and its control variate are demodulated by the control
variate's own expectation, ``L_glossy_expected`` (k_s n . V(r) over the pixel's samples,
which has the cosine and k_s that G(r) left out): the demodulated control variate averages
to exactly 1 under any kernel; its part from the scene is filtered apart (``SCENE_PARTS``).
Seeds 1-3, ratio to unfiltered 1024 on the glossy scene (before the split): by G(r), k =
0.5, 1.034; by the expectation, k = 0.3 / 0.4 / 0.5 / 1 / 2 / 5: 1.028 / 1.023 / 1.026 / 1.14
/ 1.62 / 2.54 (the normal kernel keeps apart the reflected scene and the occlusion, which
turn with the normal); with the symmetric cut below, by G(r) 1.019, by the expectation k =
0.4 / 0.5 1.009 / 1.012 (the silhouettes' share of the squared error 1.46 -> 1.13). k = 0.5:
the ground-truth scenes' filter error (seeds 1-4, from mixray's converged answer, desk /
outdoor / curved) at k = 0.3 / 0.4 / 0.5: 0.0077 / 0.0071 / 0.0068, 0.0094 / 0.0091 /
0.0089, 0.0062 / 0.0057 / 0.0054.

Filter: per quantity a world-space Gaussian of standard deviation sigma = c / Omega. The
response exp(-(sigma omega)^2 / 2) is exp(-c^2 / 2) at the estimate Omega; the estimate
overstates the measured 99 % band by a median 1.8x in flatland (2.3x diffuse) and the 3D
direct band sits at the support bound (3.7x), so c = 5 puts the 1 % point of the response
near Omega / 1.7, the band a typical pixel has. Measured (composite RMSE, sun / desk /
glossy): c = 2.5 0.0083 / 0.0051 / -, 3 0.0079 / 0.0051 / 0.0059, 4 0.0075 / 0.0050 / -,
5 0.0072 / 0.0050 / 0.0059, 7 0.0071 / 0.0051 / 0.0060. Times a kernel in the angle between
the normals of standard deviation k / B_n, B_n the quantity's band as a function of the
normal's direction (``normal_bands``): Bf for the indirect buffers, with k = 1.0 (k = 0.3:
desk 0.0052, sun 0.0080; 0.5: 0.0051, 0.0079; 1.0: 0.0051, 0.0079; 3.0: 0.0051, 0.0079, so
the bound overstates how the bounce light turns with the normal); Brho for the glossy lobe
with k = 0.5 (glossy 0.0097 -> 0.0082 before MIS, at k = 0.7; with the control variate and
the coverage samples k = 0.2 / 0.3 / 0.4 / 0.5 / 0.7 / 1.0 / 1.4 measured 0.00454 / 0.00449 /
0.00447 / 0.00447 / 0.00454 / 0.00477 / 0.00520: a wider one trades the lobe's noise for
more bias than it had); none for the
demodulated direct buffers. Two separable screen-space passes (rows, then columns). A
neighbour counts only if it holds samples of the quantity's kind (real where M > 0, virtual
where M < 1) and, on that kind's surface (the ``position_r`` / ``normal_r`` or ``_v``
buffers), its normal is within 40 degrees and its depth within 5 %: a silhouette pixel's
real samples pool with the real surface around it (measured: desk 0.0057 -> 0.0054, its
silhouette pixels' share of the squared error 16 % -> 7 %; sun 0.0102 -> 0.0100; glossy
0.0061 -> 0.0059; 35 and 50 degrees then: desk 0.0050 both). The angle was 20 degrees
while the real normals came from +-3 pixels; with +-10 (``realworld``, smoother), composite
RMSE over seeds 1-3, ratio to unfiltered 1024, glossy / desk / sun: 20 degrees 1.055 /
0.908 / 0.924, 30: 1.037 / 0.884 / 0.922, 40: 1.034 / 0.878 / 0.922, 50: 1.034 / 0.876 /
0.922, 65: 1.035 / 0.876 / 0.921 (the normal kernels weigh what turns with the normal;
a crease of 90 degrees stays apart). The centres are the pixels
whose composite needs the kind: those holding its samples, and those where only the
tracer's coverage samples saw it (``coverage``), whose values their neighbours fill (the
sun's unfiltered part from a 5 x 5 window, ``fill_from_neighbours``); the stage hands on
M = the pooled coverage wherever each kind it needs has values, else the primary samples'
M (3 seeds: desk 0.00474 -> 0.00462, glossy 0.00458 -> 0.00454, sun 0.00562 -> 0.00547).
Beside a virtual object, whose pixels hold no real samples, a real pixel's kernel is
one-sided and averages the side away from the object, where its contact shadow is lighter
(converged buffers filtered: the composite too bright in a band along the object's foot, too
dark beyond). Each pass's reach is cut to what its other side reaches (``symmetric_reaches``),
down to ``symmetric_min_taps`` = 3 pixels (none: more noise than bias removed). Seeds 1-3,
ratio to unfiltered 1024, glossy / desk / sun: no cut 1.034 / 0.878 / 0.923; floor 0 1.119 /
- / -, 2 1.024, 3 1.019 / 0.862 / 0.912, 4 1.020 / 0.863 / 0.913, 6 1.026, 8 1.031; runs also
broken where the surface test fails (real edges): 1.015 vs 1.009 (the rest's noise); the cut
on the virtual kind too: 1.012 vs 1.009 (these with the glossy normal kernel at k = 0.4). The taps reach 2 sigma, clamped
to ``max_radius_px`` = 10 pixels (14 pixels, at c = 3: desk 0.0052 -> 0.0051, sun 0.0080 ->
0.0079, with 40 % more taps; a
2 x 2 coarse level for the wide kernels measured 10 % worse RMSE: cells average across the
normal kernel). Neighbours are read packed: a surface word (fp16 depth, octahedral normal,
``pack_surface``) and a shared-exponent word per colour (``pack_shared_exponent``): 5 gathers
per tap for the real kind instead of the 8 of fp16 pairs. Each lane of a pass filters a
block of PASS_BLOCK = 4 pixels along the pass's axis (``PassBlocks``) and walks their
neighbours once, so that each neighbour's gathers and decoding serve all four: the demo's
real passes took 31 ms of kernel time with one pixel a lane, 18-20 with four, the weights'
exponential a polynomial (``fast_exp``). A kind on a small part of the image (the virtual
objects) runs on the rectangle around its pixels (``Window``): the stage 0.79 / 0.94 / 0.91
of its time on the glossy / desk / sun scenes. Textures multiply after filtering (composite
stage).

Everything from the tracer's buffers on runs as Dr.Jit kernels over one lane per pixel
(``PixelGrid``) or per block, the same code on CPU and GPU; the buffers come in as the tracer left them
(Dr.Jit arrays; numpy copies are converted), NumPy only takes the results out.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .envmap import IrradianceMap
from .flatland import brho_phong

# buffer -> (band model, occluder-slope buffer, surface kind)
# The real pairs share one kernel, the higher of their bands (``PAIRS``): the one from all
# occluders, as a ray's nearest hit is no farther than its nearest real one (lambda_dir_max
# >= lambda_dir_r_max per pixel) and the bands grow with lambda; so E_dir_r and E_ind_r take
# the all-occluder slopes (the real-only ones' 5 x 5 means cost 1.6 ms for nothing).
BUFFER_BANDS = {
    "E_dir_r": ("direct", "lambda_dir_max", "real"),
    "E_dir_rv": ("direct", "lambda_dir_max", "real"),
    "E_ind_r": ("indirect", "lambda_ind_max", "real"),
    "E_ind_rv": ("indirect", "lambda_ind_max", "real"),
    "E_dir_v": ("direct", "lambda_dir_max", "virtual"),
    "E_ind_v": ("indirect", "lambda_ind_max", "virtual"),
    "L_glossy": ("glossy", "dist_dir_min", "virtual"),
    # L_glossy's samples with nothing in the way, filtered with L_glossy's kernel: its
    # control variate (``AxisAlignedFilter.glossy_control_variate``).
    "L_glossy_free": ("glossy", "dist_dir_min", "virtual"),
    # L_glossy's part reflected from the surfaces its BRDF samples hit (``SCENE_PARTS``).
    "L_glossy_scene": ("glossy", "dist_dir_min", "virtual"),
}
# L_glossy's part from the scene is filtered apart and not demodulated, the rest (the
# environment's) demodulated with its control variate: the reflected scene does not follow
# the environment's reflection (divided by it, it took that reflection's highlights in).
# Glossy scene, seeds 1-3, ratio to unfiltered 1024: one buffer 1.012; apart and demodulated
# 1.008, apart and not 0.990 (the virtual pixels' error 3.97 -> 3.27, 1e-6 of the mean).
SCENE_PARTS = {"L_glossy": "L_glossy_scene"}
# What the stage hands on: every filtered buffer but L_glossy_free, the control variate it
# consumes, and the parts merged back (their bands and sigmas are L_glossy's).
AOV_BUFFERS = tuple(k for k in BUFFER_BANDS if k != "L_glossy_free" and k not in SCENE_PARTS.values())
# Real pairs share one kernel: the composite uses the matte E_rv / E_r, whose noise largely
# cancels (same rays) only if one kernel filters both.
PAIRS = (("E_dir_r", "E_dir_rv"), ("E_ind_r", "E_ind_rv"))
# Where the map has a sun (``bright_threshold``), the direct buffers' part from it (the
# tracer's E_sun_*) is left unfiltered and E_dir_* - E_sun_* is filtered on the rest's band.
SUN_BUFFERS = {"E_dir_r": "E_sun_r", "E_dir_rv": "E_sun_rv", "E_dir_v": "E_sun_v"}
# A sun: the texels within BRIGHT_FRACTION of the brightest's luminance, where they hold at
# least BRIGHT_MIN_SHARE of the map's power within at most BRIGHT_MAX_SOLID_ANGLE (sr, a cone
# of 1 degree's radius).
BRIGHT_FRACTION = 0.01
BRIGHT_MIN_SHARE = 0.1
BRIGHT_MAX_SOLID_ANGLE = 2 * math.pi * (1 - math.cos(math.radians(1.0)))


@dataclass
class FilterSettings:
    width_factor: float = 5.0  # c in sigma = c / Omega
    max_radius_px: int = 10
    radius_in_sigmas: float = 2.0
    normal_cos: float = math.cos(math.radians(40.0))
    normal_width: float = 1.0  # k: the normal kernel's standard deviation is k / B_n (rad)
    normal_width_glossy: float = 0.5
    depth_tolerance: float = 0.05  # relative
    symmetric_min_taps: int = 3  # the least reach a pass's one-sided cut leaves (``PixelGrid.symmetric_reach``)
    bf: float = 2.0  # clamped cosine, flatland.bf_cosine()


def environment_power(radiance: np.ndarray, l_max: int = 64) -> np.ndarray:
    """Spherical-harmonic power per degree of the map's luminance, C_l = sum_m |a_lm|^2,
    l = 0..l_max (fewer where the map's rows cannot resolve them).

    Computed by an FFT over each row (the m's) and a quadrature over rows with the
    normalised associated Legendre functions, on a map box-filtered to about 2 (l_max + 1)
    rows.
    """
    from scipy.special import sph_harm_y

    from .envmap import LUMINANCE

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


def bright_threshold(radiance: np.ndarray) -> float | None:
    """The luminance (env units) from which a texel belongs to the map's sun, or None where
    it has none (see BRIGHT_*).

    Why: a sun sets the direct band near occluders (quarry_01: Be 61 for its 7 texels, 19
    for the rest), while its own estimate has next to no noise: the tracer's table gives it a
    fixed number of each pixel's samples (``envmap.EnvSampler.table``), so an unoccluded
    pixel's sun samples all agree, and a compact sun's penumbra is about a pixel wide
    (2 z tan(1 degree) = 3.5 mm at z = 10 cm). The rest, in a shadow all of the light, has
    the noise, and is filtered on its own, lower band. The threshold sits midway between two
    texel luminances, so float rounding of a texel's luminance does not move it across."""
    from .envmap import LUMINANCE

    h, w = radiance.shape[:2]
    lum = (radiance @ LUMINANCE).ravel()
    cut = BRIGHT_FRACTION * float(lum.max())
    inside, outside = lum >= cut, lum < cut
    if not outside.any():
        return None
    sin_theta = np.repeat(np.sin(np.pi * (np.arange(h) + 0.5) / h), w)
    solid_angle = sin_theta * (2 * np.pi / w) * (np.pi / h)  # per texel, sr
    power = lum * solid_angle
    if power[inside].sum() < BRIGHT_MIN_SHARE * power.sum() or solid_angle[inside].sum() > BRIGHT_MAX_SOLID_ANGLE:
        return None
    return 0.5 * (float(lum[inside].min()) + float(lum[outside].max()))


def filtered_direct_light(radiance: np.ndarray, power: np.ndarray, table, tau: float | None):
    """(DirectBand, IrradianceMap) of the direct light the filter sees: the whole map
    (``power``: its ``environment_power``), or, where it has a sun of luminance >= ``tau``,
    the rest; ``table``: the tracer's EnvTable."""
    from .envmap import bright_texels

    if tau is None:
        return DirectBand(power), IrradianceMap(table)
    rest = ~bright_texels(radiance, tau)[..., None]
    return DirectBand(environment_power(radiance * rest)), IrradianceMap(table, tau)


def environment_band(radiance: np.ndarray, l_max: int = 64, fraction: float = 0.99) -> float:
    """Be: the 99 % band (SH degree l, radians^-1) of the luminance's non-DC power per degree,
    weighted by 1 / l^2 as a shadow edge passes it into irradiance (flatland.edge_weighted_band).
    Reported per map; the per-pixel bands use the whole spectrum (``DirectBand``)."""
    return power_band(environment_power(radiance, l_max), fraction)


def power_band(power_per_degree: np.ndarray, fraction: float = 0.99) -> float:
    """``environment_band`` of a power spectrum C_l, l = 0..l_max."""
    from .flatland import edge_weighted_band

    if not np.any(power_per_degree[1:]):
        return 0.0
    return edge_weighted_band(np.arange(power_per_degree.size), power_per_degree, fraction)


class DirectBand:
    """Omega (rad / m) of the direct irradiance per pixel from |kappa| and lambda: the
    flatland spectral estimate (flatland.spectral_band, eq. 4 with amplitudes) with this
    map's spectrum standing for Le.

    The map's harmonic power along a great circle is taken as its SH power per degree,
    |c_l|^2 = C_l / (2 C_0) relative to a unit DC (flatland's normalisation). The estimate
    is homogeneous of degree 1 in (kappa, lambda), so it is tabulated once per map over the
    share t = lambda / (|kappa| + lambda) in [0, 1], as Omega / (|kappa| + lambda), and scaled
    by |kappa| + lambda (a division per pixel instead of an angle and a square root). The sign
    of kappa relative to the occluder is unknown per pixel: the larger of the two is kept.
    Unoccluded pixels (lambda = 0: no ray hit) have no edge, only the cosine-filtered
    environment: |kappa| times the 99 % band of |c_l|^2 |cos_l|^2.
    """

    SHARES = 33

    def __init__(self, power_per_degree: np.ndarray):
        from .flatland import band_limit, cosine_power, spectral_band

        p = np.asarray(power_per_degree, float)
        self.be = power_band(p)
        env = np.concatenate([[1.0], p[1:] / (2 * max(p[0], 1e-30))])
        self.share = np.linspace(0.0, 1.0, self.SHARES)
        self.table = np.array([max(spectral_band(s * (1 - t), s * (1 - t), t, env) for s in (1.0, -1.0))
                               for t in self.share], np.float32)
        cos_p = cosine_power()
        n = min(env.size, cos_p.size)
        self.unoccluded = band_limit(np.arange(n), env[:n] * cos_p[:n])

    def __call__(self, kappa, lam):
        """Omega per pixel (mi.Float) from |kappa| and lambda (mi.Float)."""
        total = kappa + lam
        # Linear interpolation on the uniform grid of shares, by index.
        x = lam / dr.maximum(total, 1e-30) * (self.SHARES - 1)
        i = dr.minimum(mi.UInt32(x), self.SHARES - 2)
        table = mi.Float(self.table)
        g = dr.lerp(dr.gather(mi.Float, table, i), dr.gather(mi.Float, table, i + 1), x - mi.Float(i))
        return dr.select(lam > 0, total * g, kappa * float(self.unoccluded))


class PixelGrid:
    """Index arithmetic for an H x W image stored row-major as flat Dr.Jit arrays (one
    lane per pixel): the neighbour k pixels along an axis, box filters, conversions."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width
        index = dr.arange(mi.Int32, height * width)
        self.coords = (index % width, index // width)  # (column, row)
        self.index = index

    def neighbour(self, k: int, axis: int, clamp: bool = False):
        """(flat index of the pixel k steps along ``axis`` (0: along a row, 1: along a
        column), whether it lies inside the image); ``clamp`` moves outside ones to the edge."""
        extent, step = (self.width, 1) if axis == 0 else (self.height, self.width)
        c = self.coords[axis] + k
        inside = (c >= 0) & (c < extent)
        if clamp:
            c = dr.clip(c, 0, extent - 1)
        return mi.UInt32(self.index + (c - self.coords[axis]) * step), inside

    def symmetric_reach(self, holds, axis: int, limit: int):
        """Per pixel, how far (pixels, mi.Int32, at most ``limit``) the pixels holding samples
        (``holds``, mi.Bool) run unbroken along ``axis`` on both sides: the smaller of the two
        runs, the image's edge not ending one (past it there is no surface to skew towards)."""
        runs = []
        for side in (1, -1):
            alive, run = dr.full(mi.Bool, True, dr.width(holds)), mi.Int32(0)
            for k in range(1, limit + 1):
                j, inside = self.neighbour(side * k, axis)
                alive &= ~inside | dr.gather(mi.Bool, holds, j, inside)
                run += dr.select(alive, 1, 0)
            runs.append(run)
        return dr.minimum(*runs)

    def coarse(self, stride: int):
        """(the grid of every ``stride``-th pixel per axis, per coarse pixel the flat indices
        of the stride x stride pixels of its block (clamped to the image; the first its
        top-left), per pixel its block's coarse index)."""
        coarse = PixelGrid(-(-self.height // stride), -(-self.width // stride))
        col, row = coarse.coords
        sources = [mi.UInt32(dr.minimum(row * stride + dy, self.height - 1) * self.width
                             + dr.minimum(col * stride + dx, self.width - 1))
                   for dy in range(stride) for dx in range(stride)]
        col, row = self.coords
        return coarse, sources, mi.UInt32((row // stride) * coarse.width + col // stride)

    def box(self, arrays: list, size: int) -> list:
        """Means over size x size pixels of each array (odd size; edges repeat the border, as
        scipy.ndimage.uniform_filter's mode "nearest", exactly so for a prime size); one kernel
        per axis and factor for all. A size that factors, a b, is a box of a then one of b at
        stride a (9 = 3 x 3: 6 reads per pixel and axis instead of 9)."""
        factor = next((f for f in range(3, int(math.isqrt(size)) + 1, 2) if size % f == 0), size)
        stride = 1
        for part in (factor, size // factor) if factor < size else (size,):
            for axis in (0, 1):
                dr.eval(arrays)
                offsets = [self.neighbour(k * stride, axis, clamp=True)[0] for k in range(-(part // 2), part // 2 + 1)]
                arrays = [sum(dr.gather(type(x), x, j) for j in offsets) / part for x in arrays]
            stride *= part
        return arrays

    def to_drjit(self, a: np.ndarray):
        """H x W -> mi.Float, H x W x 3 -> mi.Vector3f (one lane per pixel)."""
        flat = mi.Float(np.ascontiguousarray(a, np.float32).ravel())
        if a.ndim == 3:
            return dr.gather(mi.Vector3f, flat, mi.UInt32(self.index))
        return flat

    def to_numpy(self, x) -> np.ndarray:
        """Inverse of ``to_drjit``."""
        if dr.depth_v(x) > 1:
            return np.asarray(dr.ravel(x), np.float32).reshape(self.height, self.width, 3)
        return np.asarray(x, np.float32).reshape(self.height, self.width)


CURVATURE_BASELINE_PX = 8
NORMAL_SMOOTHING_PX = 9
# Curvature is worked out on every CURVATURE_STRIDE-th pixel of each axis and read back by
# the nearest: the normals it differences are 9-pixel means, smooth at that scale.
CURVATURE_STRIDE = 2


def curvature(grid: PixelGrid, position, normal, kind_real, stride: int = CURVATURE_STRIDE):
    """|kappa| (rad / m, mi.Float): normal change per metre, the larger over the two image
    axes, the smaller of the two sides along each, taken between neighbours of the same kind
    (``kind_real``, mi.Bool); 0 where no neighbour qualifies. ``position``: world metres.

    Single-frame depth-sensor normals are noisy (a few degrees per pixel, which would read as
    curvatures of tens of rad / m), so the normals are first box-averaged over 9 x 9 pixels
    and differenced over an 8-pixel baseline: noise falls as 1 / baseline, true curvature
    does not depend on it. With ``stride`` s > 1 that runs on the image's every s-th pixel
    per axis (boxes of 9 / s pixels rounded to odd, baseline 8 / s) and each pixel takes its
    block's value.
    """
    if stride > 1:
        coarse, sources, back = grid.coarse(stride)
        kappa = _curvature(coarse, *(dr.gather(type(x), x, sources[0]) for x in (position, normal, kind_real)),
                           (NORMAL_SMOOTHING_PX // stride) | 1, CURVATURE_BASELINE_PX // stride)
        return dr.gather(mi.Float, kappa, back)
    return _curvature(grid, position, normal, kind_real, NORMAL_SMOOTHING_PX, CURVATURE_BASELINE_PX)


def _curvature(grid: PixelGrid, position, normal, kind_real, smoothing_px: int, baseline_px: int):
    """``curvature`` on ``grid`` with normals box-averaged over ``smoothing_px`` and
    differenced over ``baseline_px`` pixels."""
    smooth, = grid.box([normal], smoothing_px)
    smooth = smooth / dr.maximum(dr.norm(smooth), 1e-12)
    dr.eval(smooth)
    kappa2 = dr.zeros(mi.Float, dr.width(kind_real))  # squared rates: one square root at the end
    for axis in (0, 1):
        rate2 = dr.full(mi.Float, dr.inf, dr.width(kind_real))
        for k in (baseline_px, -baseline_px):
            j, inside = grid.neighbour(k, axis)
            d_normal2 = dr.squared_norm(dr.gather(mi.Vector3f, smooth, j, inside) - smooth)
            d_position2 = dr.squared_norm(dr.gather(mi.Vector3f, position, j, inside) - position)
            good = inside & (dr.gather(mi.Bool, kind_real, j, inside) == kind_real) & (d_position2 > 1e-12)
            rate2 = dr.select(good, dr.minimum(rate2, d_normal2 / d_position2), rate2)
        kappa2 = dr.maximum(kappa2, dr.select(dr.isfinite(rate2), rate2, 0.0))
    return dr.sqrt(kappa2)


LAMBDA_SMOOTHING_PX = 5
LAMBDA_STRIDE = 2  # occluder_slopes on 2 x 2 blocks


def occluder_slopes(grid: PixelGrid, lambda_max: dict, stride: int = LAMBDA_STRIDE) -> dict:
    """lambda (1 / m, mi.Float) per pixel from each buffer of max over rays of cos^2(theta) / z
    (the flatland cos^2(theta_occ) / z of each ray that hit; 0 where none did).

    A pixel's maximum over 16 rays is a noisy statistic (one grazing ray that meets a bump
    of the depth map sets it), so lambda is averaged over 5 x 5 pixels (a median was
    measured no better, 0.00648 vs 0.00665 composite RMSE on the demo); with ``stride`` 2
    (LAMBDA_STRIDE), over the 2 x 2 blocks' means, 3 x 3 of them (6 x 6 pixels), each pixel taking its
    block's value (the stage 0.98 x; seeds 1-3, ratio to unfiltered 1024, glossy / desk /
    sun 0.990 / 0.863 / 0.913 -> 0.988 / 0.862 / 0.913).
    """
    if stride > 1:
        coarse, sources, back = grid.coarse(stride)
        means = [sum(dr.gather(mi.Float, x, j) for j in sources) / len(sources) for x in lambda_max.values()]
        boxed = coarse.box(means, (LAMBDA_SMOOTHING_PX // stride) | 1)
        return dict(zip(lambda_max, (dr.gather(mi.Float, x, back) for x in boxed)))
    return dict(zip(lambda_max, grid.box(list(lambda_max.values()), LAMBDA_SMOOTHING_PX)))


def slope_buffer(name: str, b):
    """A lambda_*_max buffer as is; a minimum-distance buffer (metres) as 1 / z (cos^2 taken
    as 1).

    The glossy lobe gathers light around the mirror direction, not the normal, so the
    normal's cos^2 would understate its occluders: it keeps the conservative 1 / z_min
    (with cos^2 the glossy scene's RMSE rose from 0.0104 to 0.0115)."""
    if name.startswith("dist_"):
        return dr.select(dr.isfinite(b), 1.0 / dr.maximum(b, 1e-3), 0.0)
    return b


def by_nearest_exponent(exponent, per_exponent: dict, default):
    """Per pixel, the value of ``per_exponent`` (Phong exponent -> value, one per glossy
    material of the scene) for the exponent nearest the pixel's (``phong_exponent``, mean
    over its virtual samples, so a mix of materials lies between them); ``default`` where
    the pixel has none (exponent 0)."""
    best = dr.full(mi.Float, dr.inf, dr.width(exponent))
    out = default
    for n, value in per_exponent.items():
        nearer = (exponent > 0) & (dr.abs(exponent - n) < best)
        out = dr.select(nearer, value, out)
        best = dr.select(nearer, dr.abs(exponent - n), best)
    return out


# The demodulators D(n) and E[L_glossy_free] are floored at this fraction of their largest value: a map
# that is black on one side gives ~0 there, and the demodulated noise would be unbounded.
DEMODULATION_FLOOR = 1e-3

# The tracer buffers the band and filter stage reads (besides BUFFER_BANDS' values).
SURFACE_BUFFERS = ("M", "position", "normal", "position_r", "normal_r", "position_v", "normal_v", "phong_exponent",
                   "L_glossy_expected")


def filter_inputs(grid: PixelGrid, buffers: dict, lobe_bands: dict[float, float]) -> dict:
    """The tracer's buffers the stage reads, as Dr.Jit arrays (numpy copies are converted,
    in one kernel), and ``brho``, Brho (rad^-1) per pixel from its Phong exponent
    (``lobe_bands``: the scene's exponents -> flatland.brho_phong; 0 where not glossy)."""
    names = {*SURFACE_BUFFERS, *BUFFER_BANDS, *(v[1] for v in BUFFER_BANDS.values()),
             *(v for v in SUN_BUFFERS.values() if v in buffers), *(["coverage"] if "coverage" in buffers else [])}
    # The tracer's 3-vectors are Point3f / Normal3f / Color3f: one type (Vector3f) for gathers.
    out = {k: grid.to_drjit(buffers[k]) if isinstance(buffers[k], np.ndarray)
           else mi.Vector3f(buffers[k]) if dr.depth_v(buffers[k]) > 1 else buffers[k] for k in names}
    exponent = out["phong_exponent"]
    out["brho"] = by_nearest_exponent(exponent, lobe_bands, dr.zeros(mi.Float, dr.width(exponent)))
    dr.eval(out)
    return out


def pixel_bands(grid: PixelGrid, inputs: dict, camera_pos: np.ndarray, settings: FilterSettings,
                direct_band: DirectBand, env_band: float) -> dict:
    """Omega (rad / m, mi.Float) per pixel for every filtered buffer; ``inputs``:
    ``filter_inputs``; ``camera_pos``: world metres; ``direct_band``: of the direct light
    filtered (``filtered_direct_light``); ``env_band``: the whole map's Be (the glossy
    lobe's)."""
    pos, brho = inputs["position"], inputs["brho"]
    kappa = curvature(grid, pos, inputs["normal"], inputs["M"] >= 0.5)
    d_cam = dr.norm(pos - mi.Vector3f(*map(float, camera_pos)))
    slopes = occluder_slopes(grid, {d: slope_buffer(d, inputs[d]) for d in {v[1] for v in BUFFER_BANDS.values()}})
    by_model = {}  # buffers of one model and slope share their band (e.g. E_dir_rv, E_dir_v)
    for model, dist, _ in BUFFER_BANDS.values():
        if (model, dist) in by_model:
            continue
        lam = slopes[dist]
        if model == "direct":
            omega = direct_band(kappa, lam)
        elif model == "indirect":
            omega = (kappa + 2 * lam) * settings.bf
        else:
            omega = (kappa + lam) * env_band + (kappa + lam + 1.0 / dr.maximum(d_cam, 1e-3)) * brho + lam * settings.bf
        by_model[model, dist] = omega
    bands = {name: by_model[model, dist] for name, (model, dist, _) in BUFFER_BANDS.items()}
    # Each pair takes the higher of its two bands (the narrower filter, conservative for
    # both). Measured on the eval scenes, composite RMSE 0.0066 -> 0.0064 (desk), 0.021 ->
    # 0.014 (sun) against filtering each with its own band.
    for real_only, real_virtual in PAIRS:
        paired = dr.maximum(bands[real_only], bands[real_virtual])
        bands[real_only], bands[real_virtual] = paired, paired
    dr.eval(bands)
    return bands


def normal_bands(settings: FilterSettings, brho) -> dict:
    """Band (rad^-1) of each filtered quantity as a function of the normal's direction: how
    fast it changes when a neighbour's normal turns (the kappa term of the flatland bound,
    for a normal that jumps rather than bends, e.g. across depth-sensor quantisation steps).
    Indirect: Bf; glossy: Brho(n) (``brho``, per pixel); direct: 0, as it is filtered
    demodulated by D(n), which takes the normal's effect out (with the kernel of the
    cosine-filtered map's band kept, sun 0.0086 vs 0.0080)."""
    per_model = {"direct": 0.0, "indirect": settings.bf, "glossy": brho}
    return {name: per_model[model] for name, (model, _, _) in BUFFER_BANDS.items()}


OCTAHEDRAL_BITS = 8


def centre_surface(surface, holds, lanes):
    """(depth along the ray in m, unit normal) of the centres ``lanes``, read from the
    passes' ``surface`` words, where a centre that holds no sample of the kind (``holds``)
    carries its depth doubled, so that as a neighbour it fails the depth test."""
    key, nrm = unpack_surface(dr.gather(mi.UInt32, surface, lanes))
    return dr.select(dr.gather(mi.Bool, holds, lanes), key, 0.5 * key), nrm


def same_surface(key_j, nrm_j, key_i, nrm_i, tolerance, normal_cos: float):
    """Whether a neighbour (depth ``key_j`` along its ray, m, unit normal ``nrm_j``: its
    ``unpack_surface``) lies on the centre's surface (depth within ``tolerance``, m, normal
    within the angle of ``normal_cos``), with its depth difference (m) and the cosine
    between the normals. A neighbour that holds no sample of the kind (key 0 or doubled)
    fails the depth test."""
    dz = dr.abs(key_j - key_i)
    cos_ij = dr.dot(nrm_j, nrm_i)
    return (dz <= tolerance) & (cos_ij >= normal_cos), dz, cos_ij


def fill_from_neighbours(grid: PixelGrid, surface, holds, lanes, arrays: list, settings: FilterSettings,
                         radius: int = 2):
    """For the pixels ``lanes``, the mean of each of ``arrays`` (per-pixel mi.Float) over the
    (2 radius + 1)^2 window's pixels that hold samples of the kind (``holds``) on the same
    surface (``surface`` as the passes read it: depth within the depth tolerance, normal
    within the normal angle); and whether any did."""
    side = 2 * radius + 1
    row, col = mi.Int32(lanes // grid.width), mi.Int32(lanes % grid.width)
    key_i, nrm_i = centre_surface(surface, holds, lanes)
    tolerance = settings.depth_tolerance * key_i

    def body(k, count, *sums):
        r, c = row + k // side - radius, col + k % side - radius
        inside = (r >= 0) & (r < grid.height) & (c >= 0) & (c < grid.width)
        j = mi.UInt32(dr.select(inside, r * grid.width + c, 0))
        on_surface, _, _ = same_surface(*unpack_surface(dr.gather(mi.UInt32, surface, j)), key_i, nrm_i, tolerance,
                                        settings.normal_cos)
        w = dr.select(inside & dr.gather(mi.Bool, holds, j) & on_surface, 1.0, 0.0)
        return (k + 1, count + w, *(x + w * dr.gather(mi.Float, a, j) for x, a in zip(sums, arrays)))

    n = dr.width(lanes)
    out = dr.while_loop((mi.Int32(0), dr.zeros(mi.Float, n), *(dr.zeros(mi.Float, n) for _ in arrays)),
                        lambda k, *_: k < side * side, body)
    count, sums = out[1], out[2:]
    means = [x / dr.maximum(count, 1.0) for x in sums]
    dr.eval(means, count)
    return means, count > 0


def pack_surface(depth, normal):
    """A neighbour's surface as one mi.UInt32: its depth along the ray (m, mi.Float >= 0; 0
    marks a pixel without a surface of this kind) as fp16 in the low half (relative error
    <= 2^-11: a millimetre at 2 m), its unit normal (mi.Vector3f) in the high half,
    octahedral-mapped (Cigolle et al. 2014) with 8 bits per coordinate (< 1 degree, far
    inside the normal tolerance and kernels). One gather per neighbour for both."""
    rebiased = dr.minimum(depth, 65504.0) * 2.0**-112  # fp16's bits: fp32's rebiased, shifted by 13
    half = (dr.reinterpret_array(mi.UInt32, rebiased) + 0x1000) >> 13
    p = normal / dr.maximum(dr.abs(normal.x) + dr.abs(normal.y) + dr.abs(normal.z), 1e-12)
    fold = p.z < 0  # the lower hemisphere folds over the diagonals
    u = dr.select(fold, (1.0 - dr.abs(p.y)) * dr.sign(p.x), p.x)
    v = dr.select(fold, (1.0 - dr.abs(p.x)) * dr.sign(p.y), p.y)
    top = 2**OCTAHEDRAL_BITS - 1
    qu, qv = (mi.UInt32(dr.clip(dr.round((c + 1.0) * (0.5 * top)), 0, top)) for c in (u, v))
    return half | (qu << 16) | (qv << (16 + OCTAHEDRAL_BITS))


def unpack_surface(word):
    """Inverse of ``pack_surface``: (depth in m, unit normal)."""
    depth = dr.reinterpret_array(mi.Float, (word & 0xFFFF) << 13) * 2.0**112
    top = 2**OCTAHEDRAL_BITS - 1
    u = mi.Float((word >> 16) & top) * (2.0 / top) - 1.0
    v = mi.Float(word >> (16 + OCTAHEDRAL_BITS)) * (2.0 / top) - 1.0
    z = 1.0 - dr.abs(u) - dr.abs(v)
    fold = z < 0
    x = dr.select(fold, (1.0 - dr.abs(v)) * dr.sign(u), u)
    y = dr.select(fold, (1.0 - dr.abs(u)) * dr.sign(v), v)
    return depth, dr.normalize(mi.Vector3f(x, y, z))


# Filter inputs are gathered as shared-exponent colours, one 32-bit word per RGB triple (fp16
# pairs took 1.5): 9 bits of mantissa per channel (error <= 2^-9 of the pixel's largest
# channel, far below the Monte Carlo noise, rounded to nearest) are enough for a sum over
# tens of neighbours; the eval scenes' composite RMSE is unchanged in its 5th digit.
MANTISSA_BITS = 9
EXPONENT_MIN = -31  # 5 exponent bits: e in [-31, 0]


def unit_scale(channels) -> float:
    """A power of two that maps the channels' largest value into [1/4, 1/2): exact to apply
    and undo, leaving one exponent of headroom for rounding up."""
    top = float(dr.max(functools.reduce(dr.maximum, channels))[0])  # one reduction, one sync
    return 1.0 if not top > 0 else 2.0 ** -(math.floor(math.log2(top)) + 2)


def _power_of_two(exponent):
    """2^exponent (mi.Int32, within fp32's normal range) as mi.Float, from its bits."""
    return dr.reinterpret_array(mi.Float, mi.UInt32(exponent + 127) << 23)


def pack_shared_exponent(rgb, scale):
    """A non-negative colour (three mi.Float), times ``scale`` (a power of two that keeps it
    below 1/2), as one mi.UInt32 per pixel: three 9-bit mantissas and a 5-bit exponent e
    shared by the channels (as OpenGL's RGB9_E5), each channel round(x 2^(9 - e)), e the
    smallest with the largest channel below 2^e. Per channel, the error is at most 2^-9 of
    the largest channel (half a step 2^(e - 9), and the largest is >= 2^(e - 1))."""
    v = [dr.maximum(c, 0.0) * scale for c in rgb]
    top = dr.maximum(dr.maximum(v[0], v[1]), v[2])
    # floor(log2 top) + 1 from the fp32 exponent bits (top = 0 or denormal: the clamp).
    e = dr.clip(mi.Int32(dr.reinterpret_array(mi.UInt32, top) >> 23) - 126, EXPONENT_MIN, 0)
    q_top = dr.round(top * _power_of_two(MANTISSA_BITS - e))
    e = dr.select(q_top >= 2**MANTISSA_BITS, e + 1, e)  # rounding carried into the next exponent
    inv_step = _power_of_two(MANTISSA_BITS - e)
    q = [mi.UInt32(dr.round(x * inv_step)) for x in v]
    return q[0] | (q[1] << MANTISSA_BITS) | (q[2] << 2 * MANTISSA_BITS) | (mi.UInt32(e - EXPONENT_MIN) << 3 * MANTISSA_BITS)


def unpack_shared_exponent_step(word):
    """``pack_shared_exponent``'s word as (the step 2^(e - 9), its three mantissas), mi.Float:
    channel = mantissa * step (still scaled). A weighted sum multiplies the weight by the step
    once instead of each channel."""
    step = _power_of_two(mi.Int32(word >> 3 * MANTISSA_BITS) + (EXPONENT_MIN - MANTISSA_BITS))
    mask = 2**MANTISSA_BITS - 1
    return step, [mi.Float((word >> (MANTISSA_BITS * i)) & mask) for i in range(3)]


def unpack_shared_exponent(word) -> list:
    """Inverse of ``pack_shared_exponent``: the three channels (mi.Float, still scaled)."""
    step, mantissas = unpack_shared_exponent_step(word)
    return [m * step for m in mantissas]


def _exp2_fraction_polynomial(degree: int = 4) -> list[float]:
    """Coefficients (highest first) of the polynomial p(t) ~ 2^t on [0, 1] of least relative
    error at Chebyshev nodes (max relative error 2.7e-6 at degree 4)."""
    t = 0.5 - 0.5 * np.cos(np.pi * (np.arange(512) + 0.5) / 512)
    design = np.vander(t, degree + 1) / np.exp2(t)[:, None]
    return [float(c) for c in np.linalg.lstsq(design, np.ones_like(t), rcond=None)[0]]


EXP2_FRACTION = _exp2_fraction_polynomial()


def fast_exp(x):
    """e^x (mi.Float) for the filter's weights, x <= 0, to a relative error of 2.7e-6 (the
    polynomial) plus 2 |x| 2^-24 (fp32 rounding of log2(e) and of x log2(e)), and <= 2^-126
    below e^-87: 2^n p(t) with x log2(e) = n + t, n = floor. Half the instructions of dr.exp
    (no special cases): the old one-pixel-a-lane passes ran ~5 % faster with it."""
    y = dr.maximum(x * (1.0 / math.log(2.0)), -126.0)
    n = dr.floor(y)
    t = y - n
    p = EXP2_FRACTION[0]
    for c in EXP2_FRACTION[1:]:
        p = dr.fma(p, t, c)
    return p * _power_of_two(mi.Int32(n))


def _per_array(arrays: dict, fn) -> dict:
    """{key: fn(array)}, calling ``fn`` once per distinct array object (buffers of one model
    and slope share their band array, hence their sigma and kernel)."""
    done: dict[int, object] = {}
    for a in arrays.values():
        if id(a) not in done:
            done[id(a)] = fn(a)
    return {k: done[id(a)] for k, a in arrays.items()}


def symmetric_reaches(grid: PixelGrid, holds, limit: int, around: np.ndarray) -> list:
    """Per axis, ``PixelGrid.symmetric_reach`` of the pixels ``holds`` (mi.Bool), worked out
    on the rectangle within ``limit`` pixels of ``around`` (host mask, H x W, holding at
    least the pixels that hold none; elsewhere both runs reach ``limit``): a virtual object's
    surroundings, ~12 % of the demo's pixels (on the whole image: 5 ms)."""
    if not around.any():
        return [limit, limit]
    window = Window.around(grid, around, margin=limit)
    if window is None:
        return [grid.symmetric_reach(holds, axis, limit) for axis in (0, 1)]
    local = window.crop(holds)
    return [window.uncrop(window.grid.symmetric_reach(local, axis, limit), mi.Int32(limit)) for axis in (0, 1)]


class AxisAlignedFilter:
    """The bandwidth + filter stage as Dr.Jit kernels (same code on CPU and GPU): the
    tracer's buffers in (Dr.Jit arrays or numpy copies), numpy filtered buffers and AOVs out."""

    def __init__(self, shape_hw, intrinsics, camera_pos, direct_band: DirectBand, irradiance: IrradianceMap,
                 env_band: float, lobe_exponents=(),
                 settings: FilterSettings | None = None):
        """``shape_hw``: the image's (height, width); ``direct_band``, ``irradiance``: of the
        direct light filtered, the whole map's or, where the tracer splits a sun off
        (E_sun_* buffers, left unfiltered), the rest's (``filtered_direct_light``);
        ``env_band``: the whole map's Be; ``lobe_exponents``: the Phong exponents of the
        scene's glossy materials."""
        self.shape_hw = tuple(shape_hw)
        self.intr = intrinsics
        self.camera_pos = np.asarray(camera_pos, np.float64)
        self.direct_band = direct_band
        self.irradiance = irradiance
        self.env_band = env_band
        self.lobe_bands = {n: brho_phong(n) for n in lobe_exponents}
        self.settings = settings or FilterSettings()

    def __call__(self, buffers: dict) -> tuple[dict, dict]:
        """Filtered copies of the AOV_BUFFERS buffers (L_glossy's control variate is used up
        inside), and their AOVs (band, sigma_px), numpy; ``buffers``: the tracer's, Dr.Jit
        arrays or numpy copies."""
        grid = PixelGrid(*self.shape_hw)
        inputs = filter_inputs(grid, buffers, self.lobe_bands)
        bands = pixel_bands(grid, inputs, self.camera_pos, self.settings, self.direct_band, self.env_band)
        angular = normal_bands(self.settings, inputs["brho"])
        filtered, sig_px = self.filter(grid, inputs, bands, angular)
        aovs = {**_per_array({f"band_{k}": bands[k] for k in AOV_BUFFERS}, grid.to_numpy),
                **_per_array({f"sigma_px_{k}": sig_px[k] for k in AOV_BUFFERS}, grid.to_numpy)}
        return {k: grid.to_numpy(v) for k, v in filtered.items()}, aovs

    def filter(self, grid: PixelGrid, inputs: dict, bands: dict, angular: dict) -> tuple[dict, dict]:
        """The separable passes over ``inputs`` (``filter_inputs``) with per-pixel ``bands``
        (rad / m) and normal bands ``angular`` (rad^-1): (filtered mi.Vector3f per AOV_BUFFERS
        buffer and the composite's "M", sigma in pixels per buffer)."""
        s = self.settings
        cam = mi.Vector3f(*map(float, self.camera_pos))
        metres_per_px = dr.norm(inputs["position"] - cam) / (0.5 * (self.intr.fx + self.intr.fy))
        cap = s.max_radius_px / s.radius_in_sigmas
        sig_px = _per_array(bands, lambda b: dr.minimum(s.width_factor / dr.maximum(b, 1e-6) / dr.maximum(metres_per_px, 1e-6), cap))
        values = {k: [inputs[k][c] for c in range(3)] for k in BUFFER_BANDS}
        sun = {k: [inputs[v][c] for c in range(3)] for k, v in SUN_BUFFERS.items() if v in inputs}
        for k, part in sun.items():  # the rest is filtered, the sun added back unfiltered
            values[k] = [a - b for a, b in zip(values[k], part)]
        for k, part in SCENE_PARTS.items():  # each part filtered on its own
            values[k] = [a - b for a, b in zip(values[k], values[part])]
        # Per quantity and pixel, the weight is exp(-d^2 / (2 sigma^2) - f (1 - n_i . n_j)): a
        # Gaussian in world distance d (m) and, with f = (B_n / k)^2, about one in the angle
        # between the normals (1 - cos = angle^2 / 2) of standard deviation k / B_n (rad).
        inv2var = _per_array(sig_px, lambda sig: 0.5 / dr.square(dr.maximum(sig * metres_per_px, 1e-9)))
        width = {k: s.normal_width_glossy if BUFFER_BANDS[k][0] == "glossy" else s.normal_width for k in BUFFER_BANDS}
        # One falloff array per normal band and width, so that buffers of one kernel share
        # their weights in the passes (e.g. L_glossy's parts and its control variate).
        per_kernel = {}
        for k in BUFFER_BANDS:
            key = (id(angular[k]), width[k])
            if key not in per_kernel:
                b_n = angular[k]
                per_kernel[key] = (b_n / width[k]) ** 2 if isinstance(b_n, float) else dr.square(b_n / width[k])
        falloff = {k: per_kernel[id(angular[k]), width[k]] for k in BUFFER_BANDS}
        m = inputs["M"]
        cover = inputs.get("coverage", m)
        filled = {}
        # Real buffers are filtered over the pixels holding real samples, virtual ones over
        # those holding virtual samples, each on the surface of its own kind: a silhouette
        # pixel's real samples lie on the real surface behind the edge and pool with their
        # real neighbours (with the kinds kept apart by M >= 0.5 instead, the 0.1 % of
        # silhouette pixels held 16 % of the demo's squared error).
        # The centres are the pixels whose composite needs the kind: those holding its samples
        # and those where only the coverage samples saw it, whose values the neighbours fill.
        kinds = (("real", m > 0, cover > 0, "r"), ("virtual", m < 1, cover < 1, "v"))
        # Each kind's centres on the host (the rectangles around them are cut on the host).
        region = {kind: np.asarray(holds | needs, bool) for kind, holds, needs, _ in kinds}
        for kind, holds, needs, suffix in kinds:
            # A scene without glossy materials has L_glossy* = 0: nothing to filter.
            names = [k for k, v in BUFFER_BANDS.items() if v[2] == kind and (v[0] != "glossy" or self.lobe_bands)]
            centres = holds | needs
            filled[kind] = holds
            if not region[kind].any():
                continue
            # Beside a virtual object, whose pixels hold no real samples, the real passes' reach
            # is cut to what the other side reaches (``symmetric_reaches``; the virtual kind's
            # centres hold every pixel without real samples).
            reaches = (symmetric_reaches(grid, holds, s.max_radius_px, region["virtual"]) if kind == "real"
                       else [s.max_radius_px] * 2)
            # A kind on a small part of the image (the virtual objects) is filtered on the
            # rectangle around its pixels: a neighbour counts only if it holds samples of the
            # kind, so nothing outside can reach in (its full-image work took ~5 ms).
            dr.eval(values, sun)  # the kinds before: evaluated once here, not again in each consumer
            window = Window.around(grid, region[kind])
            cropped = {}  # id -> (array, its crop): a kernel shared by buffers stays shared

            def local(x):
                if window is None or isinstance(x, (int, float)):
                    return x
                if id(x) not in cropped:
                    cropped[id(x)] = (x, window.crop(x))  # holding x: its id is not reused
                return cropped[id(x)][1]

            local_inputs = {k: local(inputs[k]) for k in (f"position_{suffix}", f"normal_{suffix}", "phong_exponent",
                                                          "L_glossy_expected")}
            out, sun_out, reached = self._filter_kind(
                window.grid if window else grid, local_inputs, {k: [local(c) for c in values[k]] for k in names},
                {k: [local(c) for c in sun[k]] for k in names if k in sun},
                [(local(inv2var[k]), local(falloff[k])) for k in names],
                local(functools.reduce(dr.maximum, [sig_px[k] for k in names])), local(metres_per_px),
                local(holds), local(centres), [local(x) for x in reaches], kind, names, suffix, cam)
            put = (lambda x, full: window.uncrop(x, full)) if window else (lambda x, full: x)
            values.update({k: [put(x, full) for x, full in zip(out[k], values[k])] for k in names})
            sun.update({k: [put(x, full) for x, full in zip(sun_out[k], sun[k])] for k in sun_out})
            filled[kind] = put(reached, holds)
        for k, part in sun.items():
            values[k] = [a + b for a, b in zip(values[k], part)]
        for k, part in SCENE_PARTS.items():
            values[k] = [a + b for a, b in zip(values[k], values[part])]
        filtered = {k: mi.Vector3f(*values[k]) for k in AOV_BUFFERS}  # L_glossy_free is used up
        # The composite's coverage: the pooled one where each kind it needs has values.
        complete = ((cover == 0) | filled["real"]) & ((cover == 1) | filled["virtual"])
        filtered["M"] = dr.select(complete, cover, m)
        dr.eval(filtered)
        return filtered, sig_px

    def _filter_kind(self, grid: PixelGrid, inputs: dict, values: dict, sun: dict, kernels: list, sigma,
                     metres_per_px, holds, centres, reaches: list, kind: str, names: list, suffix: str, cam):
        """One kind's buffers ``names`` through demodulation, the two passes and the fill,
        on ``grid`` (the image or a window of it), every array on that grid: ``values``,
        ``sun``: per buffer the filtered part and the sun's (3 mi.Float each); ``kernels``:
        per buffer (1 / (2 sigma^2) in m^-2, normal falloff); ``sigma``: the widest of the
        kind's sigmas (px). Returns (the filtered values, the sun parts with the centres
        without samples filled, whether each pixel holds samples or was filled)."""
        s = self.settings
        # Each pixel's depth along its ray (m) and normal, packed in one word: 0 where it is
        # neither a centre nor holds a sample of this kind, doubled at a centre that holds
        # none (``centre_surface``); either fails the neighbours' depth test.
        depth = dr.norm(inputs[f"position_{suffix}"] - cam)
        surface = pack_surface(dr.select(holds, depth, dr.select(centres, 2.0 * depth, 0.0)), inputs[f"normal_{suffix}"])
        taps = mi.Int32(dr.minimum(dr.ceil(s.radius_in_sigmas * sigma), s.max_radius_px))
        # Per pass, cut to the symmetric reach (``reaches``, one per axis), down to
        # symmetric_min_taps: a one-sided kernel beside a virtual object averages only the side
        # away from it, where a contact shadow is lighter.
        taps = [dr.minimum(taps, dr.maximum(reach, s.symmetric_min_taps)) for reach in reaches]
        dr.eval(surface, taps, kernels, metres_per_px, holds, centres)
        demodulation = self._demodulation(inputs, names, suffix)
        dr.eval(demodulation)
        values = dict(values)
        values.update({k: [values[k][c] / d[c] for c in range(3)] for k, d in demodulation.items()})
        dr.eval(values)
        # One scale for the kind's buffers: 5 exponent bits span 2^31, so a buffer smaller
        # than the largest loses nothing above 2^-31 of the largest's values.
        # Opaque: as a literal, every new power of two would compile new pass kernels.
        scale = dr.opaque(mi.Float, unit_scale([c for k in names for c in values[k]]))
        reached = dr.zeros(mi.Bool, dr.width(holds))
        for axis in (0, 1):
            values, found = self._pass(values, names, scale, kernels, (centres, holds), surface,
                                       metres_per_px, taps[axis], axis, grid)
            reached |= found
        filled = holds | reached
        # The sun's part, left unfiltered, of a centre without samples: its neighbours'.
        sun = dict(sun)
        to_fill = dr.compress(centres & ~holds) if sun else mi.UInt32()
        if dr.width(to_fill) > 0:
            parts = list(sun)
            means, found = fill_from_neighbours(grid, surface, holds, to_fill, [c for k in parts for c in sun[k]], s)
            placed = [dr.zeros(mi.Float, dr.width(holds)) for _ in means]  # fresh: the inputs stay as they are
            for full, part in zip(placed, means):
                dr.scatter(full, part, to_fill)
            for i, k in enumerate(parts):
                sun[k] = [dr.select(holds, x, placed[3 * i + c]) for c, x in enumerate(sun[k])]
            missing = dr.zeros(mi.Bool, dr.width(holds))
            dr.scatter(missing, ~found, to_fill)
            filled &= ~missing
        values.update({k: [values[k][c] * d[c] for c in range(3)] for k, d in demodulation.items()})
        if "L_glossy" in names:  # the control variate's expectation is the primary samples'
            corrected = self.glossy_control_variate(inputs, values["L_glossy"], values["L_glossy_free"])
            values["L_glossy"] = [dr.select(holds, c, x) for c, x in zip(corrected, values["L_glossy"])]
        return values, sun, filled

    @staticmethod
    def glossy_control_variate(inputs: dict, lobe: list, free: list) -> list:
        """Filtered L_glossy with the unoccluded lobe radiance of the same samples as a
        control variate: F(L) - beta (F(L_free) - E[L_free]), E[L_free] =
        ``L_glossy_expected`` (k_s n . V(r), exact in expectation up to the lobe's part below
        the horizon). The two share the environment's sampling noise where nothing is in the
        way (per-pixel correlation 0.94 on the glossy scene), which cancels. With L = v L_free
        + B (v the visible fraction, B the reflected scene), the best beta, Cov(L, L_free) /
        Var(L_free), is v: estimated as F(L) / F(L_free) clipped to [0, 1] (1 also where the
        reflected scene outweighs the environment). beta = 1 throughout added L_free's noise
        where a real occluder hides a sun from the lobe (ground-truth outdoor scene, filter
        error 0.0127 -> 0.0143; with this beta 0.0125). Clamped at 0 (radiance). Per channel,
        mi.Float lists."""
        expected = inputs["L_glossy_expected"]
        return [dr.maximum(lob - dr.clip(lob / dr.maximum(f, 1e-30), 0.0, 1.0) * (f - expected[c]), 0.0)
                for c, (lob, f) in enumerate(zip(lobe, free))]

    def _demodulation(self, inputs: dict, names: list, suffix: str) -> dict:
        """What each buffer is divided by before filtering (and multiplied by after), the
        same quantity with nothing in the way, floored at DEMODULATION_FLOOR of its maximum:
        the direct buffers by D(n) (the occluders' effect is left, which a neighbour's turned
        normal no longer changes); L_glossy's environment part (and its control variate) by
        the expectation of its control variate, ``L_glossy_expected`` (k_s n . V(r), the
        pixel's own samples'; its part from the scene, ``SCENE_PARTS``, is not demodulated):
        the environment's reflection is taken out, what is left is its occlusion and the
        reflected scene, and the control variate averages to exactly 1 under any kernel, so
        that F(L_free) - E[L_free] keeps no bias where a kernel spans a highlight."""
        models = {BUFFER_BANDS[name][0] for name in names}
        per_model = {}  # one per model for the kind's buffers
        if "direct" in models:
            per_model["direct"] = dr.maximum(self.irradiance(inputs[f"normal_{suffix}"]),
                                             DEMODULATION_FLOOR * self.irradiance.max)
        if "glossy" in models and self.lobe_bands:
            expected = inputs["L_glossy_expected"]
            top = dr.max(functools.reduce(dr.maximum, [expected[c] for c in range(3)]))  # lazy: no sync
            floor = dr.maximum(DEMODULATION_FLOOR * top, 1e-30)  # L_glossy is 0 where its expectation is
            per_model["glossy"] = mi.Color3f(*(dr.maximum(expected[c], floor) for c in range(3)))
        return {name: per_model[BUFFER_BANDS[name][0]] for name in names
                if BUFFER_BANDS[name][0] in per_model and name not in SCENE_PARTS.values()}

    def _pass(self, values, names, scale, kernels, placement, surface, step_m, taps, axis, grid: PixelGrid):
        """One separable pass (axis 0: along rows, 1: along columns) for the centre pixels;
        ``names[i]`` uses the kernel ``kernels[i]`` = (1 / (2 sigma^2) in m^-2, normal falloff
        f), per pixel or constant, its neighbours read as shared-exponent colours scaled by
        ``scale``. ``placement``: (whether each pixel is a centre, whether it holds samples of
        the kind); ``surface``: the depth along the ray (m) on this kind's surface (0 where
        the pixel is neither a centre nor holds a sample of the kind, doubled at a centre that
        holds none) and the normal (``pack_surface``); ``step_m``: each pixel's footprint (m);
        ``taps``: its reach (pixels each side). Returns (the buffers with the centres' results,
        whether each pixel is a centre that some neighbour's samples reached).
        Each lane filters the PASS_BLOCK pixels of one block along the axis (``PassBlocks``,
        only blocks with a centre): it walks the neighbours of the whole block once, and each
        neighbour's gathers (surface and colour words) and decoding serve all its pixels.
        The world distance to a neighbour k pixels away is taken as sqrt((k step)^2 + dz^2),
        dz the depth difference: exact for a plane seen at any slant to first order, and it
        spares gathering positions. The buffers are full-size arrays with the centres replaced,
        left lazy: whatever reads them next (the other pass's packing) fuses the placement."""
        s = self.settings
        centres, holds = placement
        blocks = PassBlocks(grid, axis, PASS_BLOCK, centres)
        n = dr.width(blocks.lanes)
        # Buffers of one kernel (a pair) share its weight and weight sum: fewer loop variables
        # (each is a register in the loop).
        groups: dict[tuple, list[int]] = {}
        for g, (a, f) in enumerate(kernels):
            groups.setdefault((id(a), f if isinstance(f, float) else id(f)), []).append(g)
        members = list(groups.values())
        words = [pack_shared_exponent(values[name], scale) for name in names]
        dr.eval(words)
        # The block's pixels: what the weights need of each centre.
        pixels = []
        for p in range(PASS_BLOCK):
            index, exists = blocks.pixel(p)
            key_i, nrm_i = centre_surface(surface, holds, index)
            pixels.append(dict(
                key=key_i, normal=nrm_i, tolerance=s.depth_tolerance * dr.abs(key_i),
                taps=dr.select(exists, dr.gather(mi.Int32, taps, index), -1),  # -1: no pixel, no tap
                step=dr.gather(mi.Float, step_m, index),
                kernels=[(dr.gather(mi.Float, a, index), f if isinstance(f, float) else dr.gather(mi.Float, f, index))
                         for a, f in (kernels[m[0]] for m in members)]))
        reach = functools.reduce(dr.maximum, [q["taps"] for q in pixels])
        # Loop variables: per pixel of the block and group, 3 channel sums per member buffer,
        # then the weight sum.
        first = [sum(3 * len(m) + 1 for m in members[:q]) for q in range(len(members))]
        size = first[-1] + 3 * len(members[-1]) + 1

        def body(w, *acc):
            # The neighbour w pixels along the axis from the block's first pixel.
            j, inside = blocks.neighbour(w)
            key_j, nrm_j = unpack_surface(dr.gather(mi.UInt32, surface, j))
            colours = [unpack_shared_exponent_step(dr.gather(mi.UInt32, x, j)) for x in words]
            acc = list(acc)
            for p, q in enumerate(pixels):
                k = w - p  # its offset from pixel p
                on_surface, dz, cos_ij = same_surface(key_j, nrm_j, q["key"], q["normal"], q["tolerance"], s.normal_cos)
                ok = inside & on_surface & (dr.abs(k) <= q["taps"])
                lateral = mi.Float(k) * q["step"]
                d2 = dr.fma(lateral, lateral, dz * dz)
                for g, group in enumerate(members):
                    a, f = q["kernels"][g]
                    wgt = dr.select(ok, fast_exp(-d2 * a - f * (1.0 - cos_ij)), 0.0)
                    at = p * size + first[g]
                    for i, b in enumerate(group):
                        step_b, mantissas = colours[b]
                        w_step = wgt * step_b  # the word's step folded into the weight
                        for ch in range(3):
                            acc[at + 3 * i + ch] = dr.fma(w_step, mantissas[ch], acc[at + 3 * i + ch])
                    acc[at + 3 * len(group)] += wgt
            return (w + 1, *acc)

        out = dr.while_loop((-reach, *(dr.zeros(mi.Float, n) for _ in range(PASS_BLOCK * size))),
                            lambda w, *acc: w <= reach + (PASS_BLOCK - 1), body)[1:]
        # Per pixel of the block: the means, and a bit per group whose weights found any
        # neighbour (elsewhere the pixel keeps its own values, selected after placing).
        means = {name: [[] for _ in range(3)] for name in names}
        found = []
        for p in range(PASS_BLOCK):
            bits = mi.UInt32(0)
            for g, group in enumerate(members):
                at = p * size + first[g]
                wsum = out[at + 3 * len(group)]
                bits |= dr.select(wsum > 0, mi.UInt32(1 << g), 0)
                inv = 1.0 / dr.maximum(wsum * scale, 1e-30)
                for i, b in enumerate(group):
                    for ch in range(3):
                        means[names[b]][ch].append(out[at + 3 * i + ch] * inv)
            found.append(bits)
        placed = blocks.place([found, *(x for name in names for x in means[name])])
        bits = dr.select(centres, placed[0], 0)
        group_of = {b: g for g, group in enumerate(members) for b in group}
        result = dict(values)
        result.update({name: [dr.select((bits >> group_of[i]) & 1 != 0, x, v)
                              for x, v in zip(placed[1 + 3 * i:4 + 3 * i], values[name])] for i, name in enumerate(names)})
        return result, bits == (1 << len(members)) - 1


# A kind whose blocks with a centre are more than this share of all is filtered over all.
DENSE_ABOVE = 0.5
# Pixels per lane in the separable passes (``PassBlocks``): one neighbour's gathers and
# decoding serve this many centres. Real passes on the demo (640 x 480, 2 cores, loop kernels
# of a prototype, row + column): one pixel a lane 31.5 ms, 2: 19.5, 4: 18.0, 8: 17.1; the
# whole stage with 8 (twice the loop's accumulators, 8 x 13) took 1.04 x its time with 4.
PASS_BLOCK = 4


class PassBlocks:
    """The pixels of one separable pass in blocks of ``size`` consecutive pixels along its
    axis, one lane per block that holds a centre (``centres``, mi.Bool per pixel).
    Along rows the blocks of a row are consecutive lanes; along columns, a row of blocks is:
    either way neighbouring lanes read neighbouring memory."""

    def __init__(self, grid: PixelGrid, axis: int, size: int, centres):
        self.grid, self.axis, self.size = grid, axis, size
        self.extent, self.stride = (grid.width, 1) if axis == 0 else (grid.height, grid.width)
        self.per_line = -(-self.extent // size)
        count = (grid.height if axis == 0 else grid.width) * self.per_line
        # Which blocks hold a centre: per pixel, its block (``block_of``).
        block, _ = self.block_of(grid.index)
        holds = dr.zeros(mi.UInt32, count)
        dr.scatter(holds, 1, mi.UInt32(block), centres)
        self.lanes = mi.Int32(dr.compress(holds > 0))
        # Mostly holding (the real kind): every block is a lane, so that along rows (when the
        # blocks tile them) the lanes' results lie in pixel order and need no gather to place.
        self.dense = dr.width(self.lanes) > DENSE_ABOVE * count
        if self.dense:
            self.lanes = dr.arange(mi.Int32, count)
        self.in_pixel_order = self.dense and axis == 0 and grid.width % size == 0
        # Each block's lane (for ``place``; 0 for a block without one, whose pixels are no
        # centres and keep their values); dense, the block itself.
        self.slot = None
        if not self.dense:
            self.slot = dr.zeros(mi.UInt32, count)
            dr.scatter(self.slot, dr.arange(mi.UInt32, dr.width(self.lanes)), mi.UInt32(self.lanes))
        if axis == 0:
            line, b = self.lanes // self.per_line, self.lanes % self.per_line
            self.line_start = line * grid.width
        else:
            b, line = self.lanes // grid.width, self.lanes % grid.width
            self.line_start = line
        self.first = b * size  # the lane's first pixel's coordinate along the axis
        dr.eval(self.slot, self.line_start, self.first)

    def block_of(self, index):
        """(block, position in it) of the pixels ``index`` (mi.Int32, flat)."""
        col, row = index % self.grid.width, index // self.grid.width
        if self.axis == 0:
            return row * self.per_line + col // self.size, col % self.size
        return (row // self.size) * self.grid.width + col, row % self.size

    def pixel(self, p: int):
        """(flat index of each lane's pixel p, mi.UInt32, the block's last where it runs past
        the image's edge; whether it exists)."""
        c = self.first + p
        exists = c < self.extent
        return mi.UInt32(self.line_start + dr.minimum(c, self.extent - 1) * self.stride), exists

    def neighbour(self, w):
        """(flat index of the pixel w along the axis from each lane's first pixel, its own
        first pixel where that lies outside the image; whether it lies inside)."""
        c = self.first + w
        inside = (c >= 0) & (c < self.extent)
        return mi.UInt32(self.line_start + dr.select(inside, c, self.first) * self.stride), inside

    def place(self, results: list) -> list:
        """Full-size arrays from per-lane results, each a list of ``size`` arrays (one value
        per lane for each of the block's pixels): each pixel of a lane's block gets its own
        value, the others 0. One packet scatter per result (a lane's values are consecutive),
        all in one kernel, then one gather each, left lazy."""
        n = dr.width(self.lanes)
        flats = []
        for per_pixel in results:
            flat = dr.zeros(type(per_pixel[0]), n * self.size)
            packet = mi.ArrayXu if isinstance(per_pixel[0], mi.UInt32) else mi.ArrayXf
            dr.scatter(flat, packet(*per_pixel), dr.arange(mi.UInt32, n))
            flats.append(flat)
        dr.eval(flats)
        if self.in_pixel_order:
            return flats
        block, p = self.block_of(self.grid.index)
        lane = mi.UInt32(block) if self.slot is None else dr.gather(mi.UInt32, self.slot, mi.UInt32(block))
        index = lane * self.size + mi.UInt32(p)
        return [dr.gather(type(f), f, index) for f in flats]


class Window:
    """A rectangle of the image as a PixelGrid of its own: ``crop`` reads an image's array
    on it, ``uncrop`` puts one back."""

    def __init__(self, grid: PixelGrid, row0: int, col0: int, height: int, width: int):
        self.grid = PixelGrid(height, width)
        col, row = self.grid.coords
        self.index = mi.UInt32((row0 + row) * grid.width + col0 + col)  # each window pixel's in the image
        col, row = grid.coords[0] - col0, grid.coords[1] - row0
        self.inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
        self.back = mi.UInt32(dr.select(self.inside, row * width + col, 0))

    @classmethod
    def around(cls, grid: PixelGrid, mask, margin: int = 0) -> "Window | None":
        """The smallest window holding the pixels ``mask`` (mi.Bool, some true) and those
        within ``margin`` pixels of them along rows and columns, or None where it would cover
        more than DENSE_ABOVE of the image."""
        m = np.asarray(mask, bool).reshape(grid.height, grid.width)
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        row0, col0 = max(int(rows[0]) - margin, 0), max(int(cols[0]) - margin, 0)
        h, w = min(int(rows[-1]) + 1 + margin, grid.height) - row0, min(int(cols[-1]) + 1 + margin, grid.width) - col0
        if h * w > DENSE_ABOVE * grid.height * grid.width:
            return None
        return cls(grid, row0, col0, h, w)

    def crop(self, x):
        return dr.gather(type(x), x, self.index)

    def uncrop(self, x, outside):
        """The image's array: ``x`` (on the window) inside it, ``outside`` elsewhere."""
        return dr.select(self.inside, dr.gather(type(x), x, self.back), outside)
