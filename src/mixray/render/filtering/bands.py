"""Bandwidth: per pixel and per filtered buffer, the band Omega (rad / m) of the quantity
along the surface, from the flatland analysis (docs/fourier.md):

* kappa: the curvature of the visible surface from the normal buffer (rad / m);
* lambda: the pixel's occluder slope, max over its rays that hit of cos^2(theta) / z, 5 x 5
  means (1 / z_min for the glossy buffer), from all occluders for every buffer (a real
  pair's shared kernel takes the higher of its bands, the all-occluder one); 0 = unoccluded;
* direct: ``DirectBand``, eq. 4 with amplitudes and the map's spherical-harmonic power
  standing for Le, tabulated once per map; unoccluded, |kappa| times the cosine-filtered
  map's band;
* indirect: (|kappa| + 2 lambda) Bf (the bounce radiance seen through the cosine);
* glossy: (|kappa| + lambda) Be + (|kappa| + lambda + 1 / d_cam) Brho + lambda Bf, Brho from
  the Phong exponent; the sign of kappa relative to the occluder is unknown per pixel, so
  |kappa - lambda| is bounded by |kappa| + lambda.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..camera import kernel_vector
from ..environment import sun_texels
from ..fourier import band_limit, cosine_power, spectral_band
from ..spectrum import environment_power, power_band
from .demodulation import IrradianceMap
from .grid import PixelGrid
from .plan import BUFFER_BANDS, PAIRS, FilterSettings

CURVATURE_BASELINE_PX = 8
NORMAL_SMOOTHING_PX = 9
# Curvature is worked out on every CURVATURE_STRIDE-th pixel of each axis and read back by
# the nearest: the normals it differences are 9-pixel means, smooth at that scale.
CURVATURE_STRIDE = 2
LAMBDA_SMOOTHING_PX = 5
LAMBDA_STRIDE = 2  # occluder_slopes on 2 x 2 blocks


class DirectBand:
    """Omega (rad / m) of the direct irradiance per pixel from |kappa| and lambda: the
    spectral estimate (``fourier.spectral_band``) with this map's spectrum standing for Le.

    The map's harmonic power along a great circle is taken as its SH power per degree,
    |c_l|^2 = C_l / (2 C_0) relative to a unit DC. The estimate is homogeneous of degree 1
    in (kappa, lambda), so it is tabulated once per map over the share t = lambda / (|kappa|
    + lambda) in [0, 1], as Omega / (|kappa| + lambda), and scaled by |kappa| + lambda. The
    sign of kappa relative to the occluder is unknown per pixel: the larger of the two is
    kept. Unoccluded pixels (lambda = 0) have no edge, only the cosine-filtered environment:
    |kappa| times the 99 % band of |c_l|^2 |cos_l|^2.
    """

    SHARES = 33

    def __init__(self, power_per_degree: np.ndarray):
        p = np.asarray(power_per_degree, float)
        self.be = power_band(p)
        env = np.concatenate([[1.0], p[1:] / (2 * max(p[0], 1e-30))])
        self.share = np.linspace(0.0, 1.0, self.SHARES)
        self.table = np.array(
            [max(spectral_band(s * (1 - t), s * (1 - t), t, env) for s in (1.0, -1.0)) for t in self.share], np.float32
        )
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


def filtered_direct_light(radiance: np.ndarray, power: np.ndarray, table, sun_luminance: float | None):
    """(DirectBand, IrradianceMap) of the direct light the filter sees: the whole map
    (``power``: its ``environment_power``), or, where it has a sun (``sun_luminance``), the
    rest; ``table``: the tracer's EnvTable."""
    if sun_luminance is None:
        return DirectBand(power), IrradianceMap(table)
    rest = ~sun_texels(radiance, sun_luminance)[..., None]
    return DirectBand(environment_power(radiance * rest)), IrradianceMap(table, sun_luminance)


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
        kappa = _curvature(
            coarse,
            *(dr.gather(type(x), x, sources[0]) for x in (position, normal, kind_real)),
            (NORMAL_SMOOTHING_PX // stride) | 1,
            CURVATURE_BASELINE_PX // stride,
        )
        return dr.gather(mi.Float, kappa, back)
    return _curvature(grid, position, normal, kind_real, NORMAL_SMOOTHING_PX, CURVATURE_BASELINE_PX)


def _curvature(grid: PixelGrid, position, normal, kind_real, smoothing_px: int, baseline_px: int):
    """``curvature`` on ``grid`` with normals box-averaged over ``smoothing_px`` and
    differenced over ``baseline_px`` pixels."""
    (smooth,) = grid.box([normal], smoothing_px)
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


def occluder_slopes(grid: PixelGrid, lambda_max: dict, stride: int = LAMBDA_STRIDE) -> dict:
    """lambda (1 / m, mi.Float) per pixel from each buffer of max over rays of cos^2(theta) / z
    (0 where no ray hit).

    A pixel's maximum over 16 rays is a noisy statistic (one grazing ray that meets a bump
    of the depth map sets it), so lambda is averaged over 5 x 5 pixels; with ``stride`` 2,
    over the 2 x 2 blocks' means, 3 x 3 of them (6 x 6 pixels), each pixel taking its
    block's value.
    """
    if stride > 1:
        coarse, sources, back = grid.coarse(stride)
        means = [sum(dr.gather(mi.Float, x, j) for j in sources) / len(sources) for x in lambda_max.values()]
        boxed = coarse.box(means, (LAMBDA_SMOOTHING_PX // stride) | 1)
        return dict(zip(lambda_max, (dr.gather(mi.Float, x, back) for x in boxed)))
    return dict(zip(lambda_max, grid.box(list(lambda_max.values()), LAMBDA_SMOOTHING_PX)))


def slope_buffer(name: str, b):
    """A lambda_*_max buffer as is; a minimum-distance buffer (metres) as 1 / z (cos^2 taken
    as 1): the glossy lobe gathers light around the mirror direction, not the normal, so
    the normal's cos^2 would understate its occluders."""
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


def pixel_bands(
    grid: PixelGrid,
    inputs,
    brho,
    camera_pos: np.ndarray,
    settings: FilterSettings,
    direct_band: DirectBand,
    env_band: float,
) -> dict:
    """Omega (rad / m, mi.Float) per pixel for every filtered buffer; ``inputs``: the
    tracer's buffers (``Buffers`` of Dr.Jit arrays); ``brho``: Brho (rad^-1) per pixel;
    ``camera_pos``: world metres; ``direct_band``: of the direct light filtered
    (``filtered_direct_light``); ``env_band``: the whole map's Be (the glossy lobe's)."""
    pos = inputs.position
    kappa = curvature(grid, pos, inputs.normal, inputs.M >= 0.5)
    d_cam = dr.norm(pos - kernel_vector(camera_pos))
    slopes = occluder_slopes(
        grid, {d: slope_buffer(d, getattr(inputs, d)) for d in {v[1] for v in BUFFER_BANDS.values()}}
    )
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
    # Each pair takes the higher of its two bands: the narrower filter, conservative for both.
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
    demodulated by D(n), which takes the normal's effect out."""
    per_model = {"direct": 0.0, "indirect": settings.bf, "glossy": brho}
    return {name: per_model[model] for name, (model, _, _) in BUFFER_BANDS.items()}
