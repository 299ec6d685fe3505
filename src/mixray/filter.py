"""Bandwidth + filter stage: the Fourier-derived axis-aligned filter.

What is filtered (``BUFFER_BANDS``): E_dir_r, E_dir_rv, E_ind_r, E_ind_rv on real surfaces,
E_dir_v, E_ind_v, L_glossy on virtual ones. Each real pair shares one kernel, the narrower
of its two bands, so that the matte E_rv / E_r keeps the correlation of its shared samples
(filtering the virtual objects' effect dE = E_r - E_rv on its own band instead measured
the same: sun 0.0103 vs 0.0102, desk 0.0057 vs 0.0057, glossy 0.0062 vs 0.0061).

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

Filter: per quantity a world-space Gaussian of standard deviation sigma = c / Omega (c = 3:
the response exp(-(sigma omega)^2 / 2) is 0.01 at the estimate and 0.32 at a third of it;
measured against a converged reference, composite RMSE desk 0.0056 / 0.0054 / 0.0054 and
sun 0.0129 / 0.0129 / 0.0129 for c = 2 / 3 / 4, glossy 0.0091 / 0.0097 / 0.0104: most
pixels sit at the radius clamp), times a kernel in the angle between the
normals of standard deviation k / B_n, B_n the quantity's band as a function of the
normal's direction (``normal_bands``): a normal that jumps (depth-sensor quantisation
steps, a curved virtual surface) changes the irradiance by as much as the band says, which
a fixed normal threshold ignores. k = 0.3 (0.7 for the glossy lobe), measured on the three
eval-filter scenes: sun 0.0129 -> 0.0102 (dE variant: k = 0.5 0.0114, 0.7 0.0122), desk 0.0054 ->
0.0057, glossy 0.0097 -> 0.0082 (before MIS; k = 0.3 for the lobe: 0.0107). Two separable
screen-space passes (rows, then columns). A neighbour counts
only if it holds samples of the quantity's kind (real where M > 0, virtual where M < 1)
and, on that kind's surface (the ``position_r`` / ``normal_r`` or ``_v`` buffers), its
normal is within 20 degrees and its depth within 5 %: a silhouette pixel's real samples
pool with the real surface around it (measured: desk 0.0057 -> 0.0054, its silhouette
pixels' share of the squared error 16 % -> 7 %; sun 0.0102 -> 0.0100; glossy 0.0061 ->
0.0059). The taps reach 2 sigma, clamped to ``max_radius_px`` = 10 pixels (2.5 sigma and
12 pixels measured the same RMSE with 20 % more taps; a 2 x 2 coarse level for the wide
kernels measured 10 % worse RMSE: cells average across the normal kernel). Textures
multiply after filtering (composite stage).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# buffer -> (band model, occluder-slope buffer, surface kind)
BUFFER_BANDS = {
    "E_dir_r": ("direct", "lambda_dir_r_max", "real"),
    "E_dir_rv": ("direct", "lambda_dir_max", "real"),
    "E_ind_r": ("indirect", "lambda_ind_r_max", "real"),
    "E_ind_rv": ("indirect", "lambda_ind_max", "real"),
    "E_dir_v": ("direct", "lambda_dir_max", "virtual"),
    "E_ind_v": ("indirect", "lambda_ind_max", "virtual"),
    "L_glossy": ("glossy", "dist_dir_min", "virtual"),
}
# Real pairs share one kernel: the composite uses the matte E_rv / E_r, whose noise largely
# cancels (same rays) only if one kernel filters both.
PAIRS = (("E_dir_r", "E_dir_rv"), ("E_ind_r", "E_ind_rv"))


@dataclass
class FilterSettings:
    width_factor: float = 3.0  # c in sigma = c / Omega
    max_radius_px: int = 10
    radius_in_sigmas: float = 2.0
    normal_cos: float = math.cos(math.radians(20.0))
    normal_width: float = 0.3  # k: the normal kernel's standard deviation is k / B_n (rad)
    normal_width_glossy: float = 0.7
    depth_tolerance: float = 0.05  # relative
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
    angle phi = atan2(lambda, |kappa|) and scaled by sqrt(kappa^2 + lambda^2). The sign of
    kappa relative to the occluder is unknown per pixel: the larger of the two is kept.
    Unoccluded pixels (lambda = 0: no ray hit) have no edge, only the cosine-filtered
    environment: |kappa| times the 99 % band of |c_l|^2 |cos_l|^2.
    """

    ANGLES = 33

    def __init__(self, power_per_degree: np.ndarray):
        from .flatland import band_limit, cosine_power, spectral_band

        p = np.asarray(power_per_degree, float)
        self.be = power_band(p)
        env = np.concatenate([[1.0], p[1:] / (2 * max(p[0], 1e-30))])
        self.phi = np.linspace(0.0, np.pi / 2, self.ANGLES)
        self.table = np.array([max(spectral_band(s * np.cos(f), s * np.cos(f), np.sin(f), env) for s in (1.0, -1.0))
                               for f in self.phi], np.float32)
        cos_p = cosine_power()
        n = min(env.size, cos_p.size)
        self.unoccluded = band_limit(np.arange(n), env[:n] * cos_p[:n])

    def __call__(self, kappa: np.ndarray, lam: np.ndarray) -> np.ndarray:
        # Linear interpolation on the uniform angle grid by index (np.interp's search is 5x slower).
        x = np.arctan2(lam, kappa, dtype=np.float32) * np.float32((self.ANGLES - 1) / (np.pi / 2))
        i = np.minimum(x.astype(np.int32), self.ANGLES - 2)
        t = x - i
        g = self.table[i] * (1 - t) + self.table[i + 1] * t
        return np.where(lam > 0, np.hypot(kappa, lam) * g, kappa * np.float32(self.unoccluded)).astype(np.float32)


def _norm3(v: np.ndarray) -> np.ndarray:
    """|v| over the last axis of size 3 (explicit sums: NumPy's axis reductions over a
    length-3 axis are several times slower)."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


def _one_sided_rate(a: np.ndarray, p: np.ndarray, ok: np.ndarray, axis: int, step: int = 2) -> np.ndarray:
    """|a(i + s) - a(i)| / |p(i + s) - p(i)| per pixel, the smaller of the two sides, over
    neighbours flagged ``ok``; +inf where neither side is usable."""
    def shifted(x, k):
        out = np.roll(x, -k, axis=axis)
        edge = [slice(None)] * out.ndim
        edge[axis] = slice(-k, None) if k > 0 else slice(None, -k)
        out[tuple(edge)] = np.inf if out.dtype.kind == "f" else False
        return out

    rates = []
    for k in (step, -step):
        da = _norm3(shifted(a, k) - a)
        dp = _norm3(shifted(p, k) - p)
        good = shifted(ok, k) & ok & np.isfinite(da) & (dp > 1e-6)
        rates.append(np.where(good, da / np.where(good, dp, 1.0), np.inf))
    return np.minimum(*rates)


CURVATURE_BASELINE_PX = 8
NORMAL_SMOOTHING_PX = 9


def curvature(position: np.ndarray, normal: np.ndarray, kind_real: np.ndarray) -> np.ndarray:
    """|kappa| (rad / m): normal change per metre, the larger over the two image axes, taken
    between neighbours of the same kind; 0 where no neighbour qualifies.

    Single-frame depth-sensor normals are noisy (a few degrees per pixel, which would read as
    curvatures of tens of rad / m), so the normals are first box-averaged over 9 x 9 pixels
    and differenced over an 8-pixel baseline: noise falls as 1 / baseline, true curvature
    does not depend on it.
    """
    from scipy.ndimage import uniform_filter

    smooth = np.stack([uniform_filter(normal[..., i], NORMAL_SMOOTHING_PX, mode="nearest") for i in range(3)], -1)
    smooth /= np.maximum(_norm3(smooth), 1e-12)[..., None]
    kappas = []
    for axis in (0, 1):
        same = kind_real == np.roll(kind_real, -CURVATURE_BASELINE_PX, axis=axis)
        rate = _one_sided_rate(smooth, position, same, axis, CURVATURE_BASELINE_PX)
        kappas.append(np.where(np.isfinite(rate), rate, 0.0))
    return np.maximum(*kappas).astype(np.float32)


LAMBDA_SMOOTHING_PX = 5


def occluder_slope(lambda_max: np.ndarray) -> np.ndarray:
    """lambda (1 / m) per pixel from a buffer of max over rays of cos^2(theta) / z (the
    flatland cos^2(theta_occ) / z of each ray that hit; 0 where none did).

    A pixel's maximum over 16 rays is a noisy statistic (one grazing ray that meets a bump
    of the depth map sets it), so lambda is averaged over 5 x 5 pixels (a median was
    measured no better, 0.00648 vs 0.00665 composite RMSE on the demo, and costs ~0.1 s per
    buffer at 640 x 480 on 2 cores).
    """
    from scipy.ndimage import uniform_filter

    return uniform_filter(np.asarray(lambda_max, np.float32), LAMBDA_SMOOTHING_PX, mode="nearest")


def _slope_buffer(buffers: dict, name: str) -> np.ndarray:
    """A lambda_*_max buffer as is; a minimum-distance buffer as 1 / z (cos^2 taken as 1).

    The glossy lobe gathers light around the mirror direction, not the normal, so the
    normal's cos^2 would understate its occluders: it keeps the conservative 1 / z_min
    (with cos^2 the glossy scene's RMSE rose from 0.0104 to 0.0115)."""
    b = buffers[name]
    if name.startswith("dist_"):
        return np.where(np.isfinite(b), 1.0 / np.maximum(b, 1e-3), 0.0).astype(np.float32)
    return b


def lobe_band(exponents: np.ndarray) -> np.ndarray:
    """Brho (rad^-1) per pixel from the Phong exponent (0 where not glossy)."""
    from .flatland import brho_phong

    brho = np.zeros_like(exponents)
    for n in np.unique(exponents[exponents > 0]):
        brho[exponents == n] = brho_phong(float(n))
    return brho


def pixel_bands(buffers: dict, be: float, camera_pos: np.ndarray, settings: FilterSettings,
                direct_band: DirectBand, brho: np.ndarray) -> dict[str, np.ndarray]:
    """Omega (rad / m) per pixel for every filtered buffer; ``brho``: ``lobe_band`` of the
    Phong exponents."""
    pos, nrm = buffers["position"], buffers["normal"]
    kind_real = buffers["M"] >= 0.5
    kappa = curvature(pos, nrm, kind_real)
    d_cam = _norm3(pos - camera_pos)
    slopes = {d: occluder_slope(_slope_buffer(buffers, d)) for d in {v[1] for v in BUFFER_BANDS.values()}}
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
            omega = (kappa + lam) * be + (kappa + lam + 1.0 / np.maximum(d_cam, 1e-3)) * brho + lam * settings.bf
        by_model[model, dist] = omega.astype(np.float32)
    bands = {name: by_model[model, dist] for name, (model, dist, _) in BUFFER_BANDS.items()}
    # Each pair takes the higher of its two bands (the narrower filter, conservative for
    # both). Measured on the eval scenes, composite RMSE 0.0066 -> 0.0064 (desk), 0.021 ->
    # 0.014 (sun) against filtering each with its own band.
    for real_only, real_virtual in PAIRS:
        paired = np.maximum(bands[real_only], bands[real_virtual])
        bands[real_only], bands[real_virtual] = paired, paired
    return bands


def normal_bands(direct_band: DirectBand, settings: FilterSettings, brho: np.ndarray) -> dict[str, np.ndarray | float]:
    """Band (rad^-1) of each filtered quantity as a function of the normal's direction: how
    fast it changes when a neighbour's normal turns (the kappa term of the flatland bound,
    for a normal that jumps rather than bends, e.g. across depth-sensor quantisation steps).
    Direct: the cosine-filtered environment (``DirectBand.unoccluded``: 2 for
    brown_photostudio_06, 4 for quarry_01's sun); indirect: Bf; glossy: Brho(n)."""
    per_model = {"direct": direct_band.unoccluded, "indirect": settings.bf, "glossy": brho}
    return {name: per_model[model] for name, (model, _, _) in BUFFER_BANDS.items()}


NORMAL_BITS = 10


def pack_normals(normal: np.ndarray) -> np.ndarray:
    """Unit normals (..., 3) as one uint32 each, 10 bits per component (steps of 0.002, far
    below the normal tolerance): one gather per neighbour instead of three."""
    q = np.clip(np.rint((np.asarray(normal, np.float32) + 1.0) * (0.5 * (2**NORMAL_BITS - 1))), 0, 2**NORMAL_BITS - 1)
    q = q.astype(np.uint32)
    return q[..., 0] | (q[..., 1] << NORMAL_BITS) | (q[..., 2] << (2 * NORMAL_BITS))


def unpack_normals(packed):
    """Dr.Jit inverse of ``pack_normals`` (not renormalised: |n| is within 0.3 % of 1)."""
    import mitsuba as mi

    mask = 2**NORMAL_BITS - 1
    scale = 2.0 / mask
    return mi.Vector3f(mi.Float(packed & mask) * scale - 1.0, mi.Float((packed >> NORMAL_BITS) & mask) * scale - 1.0,
                       mi.Float((packed >> (2 * NORMAL_BITS)) & mask) * scale - 1.0)


def _per_array(arrays: dict, fn) -> dict:
    """{key: fn(array)}, calling ``fn`` once per distinct array object (buffers of one model
    and slope share their band array, hence their sigma and kernel)."""
    done: dict[int, object] = {}
    for a in arrays.values():
        if id(a) not in done:
            done[id(a)] = fn(a)
    return {k: done[id(a)] for k, a in arrays.items()}


class AxisAlignedFilter:
    """The separable screen-space passes as Dr.Jit kernels (same code on CPU and GPU)."""

    def __init__(self, intrinsics, camera_pos, settings: FilterSettings | None = None):
        self.intr = intrinsics
        self.camera_pos = np.asarray(camera_pos, np.float64)
        self.settings = settings or FilterSettings()

    def metres_per_px(self, buffers: dict) -> np.ndarray:
        """Footprint of a pixel at the visible surface (metres), for a fronto-parallel view."""
        return _norm3(buffers["position"] - self.camera_pos) / (0.5 * (self.intr.fx + self.intr.fy))

    def sigmas_px(self, bands: dict, metres_per_px: np.ndarray) -> dict[str, np.ndarray]:
        """Gaussian sigma in pixels per buffer: sigma_world / (metres per pixel there)."""
        s = self.settings
        cap = s.max_radius_px / s.radius_in_sigmas
        return _per_array(bands, lambda b: np.minimum(s.width_factor / np.maximum(b, 1e-6) / np.maximum(metres_per_px, 1e-6),
                                                      cap).astype(np.float32))

    def __call__(self, buffers: dict, bands: dict, angular: dict) -> tuple[dict, dict]:
        """Filtered copies of the BUFFER_BANDS buffers, and the AOVs (band, sigma_px)."""
        import drjit as dr
        import mitsuba as mi

        s = self.settings
        h, w = buffers["M"].shape
        metres_per_px = self.metres_per_px(buffers)
        sig_px = self.sigmas_px(bands, metres_per_px)
        flat = lambda a: mi.Float(np.ascontiguousarray(a, np.float32).ravel())  # noqa: E731
        values = {k: [flat(buffers[k][..., c]) for c in range(3)] for k in BUFFER_BANDS}
        # Per quantity and pixel, the weight is exp(-d^2 / (2 sigma^2) - f (1 - n_i . n_j)): a
        # Gaussian in world distance d (m) and, with f = (B_n / k)^2, about one in the angle
        # between the normals (1 - cos = angle^2 / 2) of standard deviation k / B_n (rad).
        inv2var = _per_array(sig_px, lambda sig: flat(0.5 / np.maximum(sig * metres_per_px, 1e-9) ** 2))
        width = {k: s.normal_width_glossy if BUFFER_BANDS[k][0] == "glossy" else s.normal_width for k in BUFFER_BANDS}
        falloff = {k: float((angular[k] / width[k]) ** 2) if np.isscalar(angular[k])
                   else flat((np.asarray(angular[k], np.float32) / width[k]) ** 2) for k in BUFFER_BANDS}
        footprint = flat(metres_per_px)
        m = buffers["M"].ravel()
        # Real buffers are filtered over the pixels holding real samples, virtual ones over
        # those holding virtual samples, each on the surface of its own kind: a silhouette
        # pixel's real samples lie on the real surface behind the edge and pool with their
        # real neighbours (with the kinds kept apart by M >= 0.5 instead, the 0.1 % of
        # silhouette pixels held 16 % of the demo's squared error).
        for kind, holds, suffix in (("real", m > 0, "r"), ("virtual", m < 1, "v")):
            names = [k for k, v in BUFFER_BANDS.items() if v[2] == kind]
            lanes = np.flatnonzero(holds)
            if lanes.size == 0:
                continue
            # The neighbour's depth along its ray (m), NaN where it holds no sample of this
            # kind (NaN fails every comparison); its normal, packed.
            depth = _norm3(buffers[f"position_{suffix}"] - self.camera_pos).ravel()
            key = flat(np.where(holds, depth, np.nan))
            nrm = mi.UInt32(pack_normals(buffers[f"normal_{suffix}"]).ravel())
            sigma = np.max(np.stack([sig_px[k].ravel()[lanes] for k in names]), axis=0)
            taps = mi.Int32(np.minimum(np.ceil(s.radius_in_sigmas * sigma), s.max_radius_px).astype(np.int32))
            kernels = [(inv2var[k], falloff[k]) for k in names]
            centre = mi.Int32(lanes.astype(np.int32))
            step_m = dr.gather(mi.Float, footprint, centre)
            for axis in (0, 1):
                values = self._pass(values, names, kernels, centre, key, step_m, taps, nrm, axis, w, h)
        dr.eval(values)
        filtered = {k: np.stack([np.asarray(v, np.float32) for v in values[k]], -1).reshape(h, w, 3) for k in BUFFER_BANDS}
        aovs = {**{f"band_{k}": bands[k] for k in BUFFER_BANDS}, **{f"sigma_px_{k}": sig_px[k] for k in BUFFER_BANDS}}
        return filtered, aovs

    def _pass(self, values, names, kernels, lanes, key, step_m, taps, nrm, axis, width, height):
        """One separable pass (axis 0: along rows, 1: along columns) for the centre pixels
        ``lanes``; ``names[i]`` uses the kernel ``kernels[i]`` = (1 / (2 sigma^2) in m^-2, normal
        falloff f), per pixel or constant. ``key``: depth along the ray (m) on this kind's
        surface, NaN where the pixel holds no sample of it; ``step_m``: the centre's pixel footprint (m); ``nrm``: packed normals.
        The world distance to a neighbour k pixels away is taken as sqrt((k step)^2 + dz^2),
        dz the depth difference: exact for a plane seen at any slant to first order, and it
        spares gathering positions. Returns full-size arrays with the centres replaced."""
        import drjit as dr
        import mitsuba as mi

        s = self.settings
        coord = lanes % width if axis == 0 else lanes // width
        extent, step = (width, 1) if axis == 0 else (height, width)
        key_i = dr.gather(mi.Float, key, lanes)
        nrm_i = unpack_normals(dr.gather(mi.UInt32, nrm, lanes))
        tolerance = s.depth_tolerance * dr.abs(key_i)
        kernels_i = [(dr.gather(mi.Float, a, lanes), f if isinstance(f, float) else dr.gather(mi.Float, f, lanes))
                     for a, f in kernels]

        def cond(k, *acc):
            return k <= taps

        def body(k, *acc):
            c = coord + k
            inside = (c >= 0) & (c < extent)
            j = mi.UInt32(dr.select(inside, lanes + k * step, lanes))
            dz = dr.abs(dr.gather(mi.Float, key, j, inside) - key_i)
            ok = inside & (dz <= tolerance)  # holds this kind, depth within tolerance
            cos_ij = dr.dot(unpack_normals(dr.gather(mi.UInt32, nrm, j, ok)), nrm_i)
            ok &= cos_ij >= s.normal_cos
            lateral = mi.Float(k) * step_m
            d2 = lateral * lateral + dz * dz
            turn = 1.0 - cos_ij
            acc = list(acc)
            for g, name in enumerate(names):
                a, f = kernels_i[g]
                wgt = dr.select(ok, dr.exp(-d2 * a - f * turn), 0.0)
                for ch in range(3):
                    acc[4 * g + ch] = acc[4 * g + ch] + wgt * dr.gather(mi.Float, values[name][ch], j, ok)
                acc[4 * g + 3] = acc[4 * g + 3] + wgt
            return (k + 1, *acc)

        n = dr.width(lanes)
        out = dr.while_loop((-taps, *(dr.zeros(mi.Float, n) for _ in range(4 * len(names)))), cond, body)
        result = dict(values)
        for g, name in enumerate(names):
            wsum = out[1 + 4 * g + 3]
            new = []
            for ch in range(3):
                full = mi.Float(values[name][ch])  # scatter copies on write: the input stays intact
                centre = dr.gather(mi.Float, values[name][ch], lanes)
                dr.scatter(full, dr.select(wsum > 0, out[1 + 4 * g + ch] / dr.maximum(wsum, 1e-30), centre), lanes)
                new.append(full)
            result[name] = new
        return result
