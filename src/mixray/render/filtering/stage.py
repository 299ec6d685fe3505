"""The bandwidth + filter stage (Algorithm 1's filtering step): the Fourier-derived
axis-aligned filter over the tracer's buffers.

Per buffer and pixel (``plan.BUFFER_BANDS``), the band Omega (``bands``) sets a world-space
Gaussian of standard deviation sigma = c / Omega, times a kernel in the angle between the
normals of standard deviation k / B_n, B_n the quantity's band as a function of the
normal's direction; the kernel runs as two separable screen-space passes (``passes``). Real
buffers are filtered over the pixels holding real samples, virtual ones over those holding
virtual samples, each on its own kind's surface, so a silhouette pixel's real samples pool
with the real surface behind the edge. Each real pair shares one kernel, so the matte E_rv
/ E_r keeps the correlation of its shared samples. The direct buffers and L_glossy are
filtered demodulated (``demodulation``); a sun's part of the direct light is left
unfiltered; L_glossy's environment part takes its unoccluded copy as a control variate.
Textures multiply after filtering (composite stage). docs/method/filter.md gives the
reasons and figures.

Everything runs as Dr.Jit kernels over one lane per pixel or per block, the same code on
CPU and GPU; NumPy only takes the results out.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ...timing import section
from ..buffers import Buffers
from ..camera import kernel_vector
from ..device import evaluate
from ..fourier import brho_phong
from .accumulation import narrow_sigmas
from .bands import DirectBand, by_nearest_exponent, normal_bands, pixel_bands
from .demodulation import IrradianceMap, demodulators
from .grid import PixelGrid, Window
from .packing import pack_surface, unit_scale
from .passes import PassArrays, fill_from_neighbours, per_array, separable_pass, symmetric_reaches
from .plan import AOV_BUFFERS, BUFFER_BANDS, SCENE_PARTS, SUN_BUFFERS, SURFACE_BUFFERS, FilterSettings


def filter_inputs(grid: PixelGrid, buffers: Buffers) -> Buffers:
    """The tracer's buffers the stage reads, as Dr.Jit arrays, one type (mi.Vector3f) for
    every 3-vector (numpy copies are converted, in one kernel)."""
    names = {*SURFACE_BUFFERS, *BUFFER_BANDS, *(v[1] for v in BUFFER_BANDS.values()), *SUN_BUFFERS.values()}

    def device(x):
        if isinstance(x, np.ndarray):
            return grid.to_drjit(x)
        return mi.Vector3f(x) if dr.depth_v(x) > 1 else x

    return evaluate(Buffers(**{k: device(getattr(buffers, k)) for k in names if getattr(buffers, k) is not None}))


def glossy_control_variate(lobe_expected, lobe: list, free: list) -> list:
    """Filtered L_glossy with the unoccluded lobe radiance of the same samples as a control
    variate: F(L) - beta (F(L_free) - E[L_free]), E[L_free] = ``lobe_expected`` (k_s n .
    V(r)). The two share the environment's sampling noise where nothing is in the way, which
    cancels. With L = v L_free + B (v the visible fraction, B the reflected scene), the best
    beta, Cov(L, L_free) / Var(L_free), is v: estimated as F(L) / F(L_free) clipped to [0,
    1]. Clamped at 0 (radiance). Per channel, mi.Float lists."""
    return [
        dr.maximum(lob - dr.clip(lob / dr.maximum(f, 1e-30), 0.0, 1.0) * (f - lobe_expected[c]), 0.0)
        for c, (lob, f) in enumerate(zip(lobe, free))
    ]


@dataclass
class KindPlan:
    """One surface kind's share of the stage, every array on ``grid`` (the image or a
    window of it): its buffers ``names``, its surface (``position`` world metres, unit
    ``normal``), the pixels' L_glossy_expected, per buffer its kernel (1 / (2 sigma^2) in
    m^-2, normal falloff), the widest sigma (px), each pixel's footprint (m), which pixels
    hold the kind's samples and which are centres, and per axis the reach (px)."""

    grid: PixelGrid
    names: list
    position: object
    normal: object
    lobe_expected: object
    kernels: list
    sigma: object
    metres_per_px: object
    holds: object
    centres: object
    reaches: list


class AxisAlignedFilter:
    """The bandwidth + filter stage: the tracer's buffers in (Dr.Jit arrays or numpy copies),
    numpy filtered buffers and AOVs out."""

    def __init__(
        self,
        shape_hw,
        intrinsics,
        camera_pos,
        direct_light: tuple[DirectBand, IrradianceMap],
        env_band: float,
        lobe_exponents=(),
        settings: FilterSettings | None = None,
    ):
        """``shape_hw``: the image's (height, width); ``camera_pos``: world metres;
        ``direct_light``: (DirectBand, IrradianceMap) of the direct light filtered, the whole
        map's or, where the tracer splits a sun off, the rest's
        (``bands.filtered_direct_light``); ``env_band``: the whole map's Be;
        ``lobe_exponents``: the Phong exponents of the scene's glossy materials."""
        self.shape_hw = tuple(shape_hw)
        self.intr = intrinsics
        self.camera_pos = np.asarray(camera_pos, np.float64)
        self.direct_band, self.irradiance = direct_light
        self.env_band = env_band
        self.lobe_bands = {n: brho_phong(n) for n in lobe_exponents}
        self.settings = settings or FilterSettings()

    def __call__(self, buffers: Buffers, profile: dict | None = None, spp: dict | None = None) -> tuple[dict, dict]:
        """Filtered copies of the AOV_BUFFERS buffers and the composite's M (numpy, by
        name), and their AOVs (``band_<buffer>`` in rad / m, ``sigma_px_<buffer>``);
        ``profile``: where given, the sections' wall times (s) are added to it; ``spp``:
        {buffer: H x W effective samples per pixel} of accumulated buffers, which narrow
        their kernels (``accumulation``; a frame's own buffers keep the band's width)."""
        grid = PixelGrid(*self.shape_hw)
        with section(profile, "filter.bands"):
            inputs = filter_inputs(grid, buffers)
            exponent = inputs.phong_exponent
            brho = by_nearest_exponent(exponent, self.lobe_bands, dr.zeros(mi.Float, dr.width(exponent)))
            bands = pixel_bands(grid, inputs, brho, self.camera_pos, self.settings, self.direct_band, self.env_band)
        angular = normal_bands(self.settings, brho)
        filtered, sig_px = self.run_passes(grid, inputs, bands, angular, profile, spp)
        with section(profile, "filter.to_numpy"):
            aovs = {
                **per_array({f"band_{k}": bands[k] for k in AOV_BUFFERS}, grid.to_numpy),
                **per_array({f"sigma_px_{k}": sig_px[k] for k in AOV_BUFFERS}, grid.to_numpy),
            }
            out = {k: grid.to_numpy(v) for k, v in filtered.items()}
        return out, aovs

    def run_passes(
        self, grid: PixelGrid, inputs: Buffers, bands: dict, angular: dict, profile: dict | None = None, spp=None
    ):
        """The separable passes over ``inputs`` (``filter_inputs``) with per-pixel ``bands``
        (rad / m) and normal bands ``angular`` (rad^-1): (filtered mi.Vector3f per AOV_BUFFERS
        buffer and the composite's "M", sigma in pixels per buffer)."""
        s = self.settings
        cam = kernel_vector(self.camera_pos)
        metres_per_px = dr.norm(inputs.position - cam) / (0.5 * (self.intr.fx + self.intr.fy))
        cap = s.max_radius_px / s.radius_in_sigmas
        sig_px = per_array(
            bands, lambda b: dr.minimum(s.width_factor / dr.maximum(b, 1e-6) / dr.maximum(metres_per_px, 1e-6), cap)
        )
        if spp:
            sig_px = narrow_sigmas(sig_px, spp, grid.to_drjit, s.calibrated_spp)
        values = {k: [getattr(inputs, k)[c] for c in range(3)] for k in BUFFER_BANDS}
        sun = {
            k: [getattr(inputs, v)[c] for c in range(3)]
            for k, v in SUN_BUFFERS.items()
            if getattr(inputs, v) is not None
        }
        for k, part in sun.items():  # the rest is filtered, the sun added back unfiltered
            values[k] = [a - b for a, b in zip(values[k], part)]
        for k, part in SCENE_PARTS.items():  # each part filtered on its own
            values[k] = [a - b for a, b in zip(values[k], values[part])]
        # Per quantity and pixel, the weight is exp(-d^2 / (2 sigma^2) - f (1 - n_i . n_j)): a
        # Gaussian in world distance d (m) and, with f = (B_n / k)^2, about one in the angle
        # between the normals (1 - cos = angle^2 / 2) of standard deviation k / B_n (rad).
        inv2var = per_array(sig_px, lambda sig: 0.5 / dr.square(dr.maximum(sig * metres_per_px, 1e-9)))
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
        m = inputs.M
        cover = inputs.real_fraction
        filled = {}
        # The centres are the pixels whose composite needs the kind: those holding its samples
        # and those where only the footprint samples saw it, whose values the neighbours fill.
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
            with section(profile, f"filter.{kind}"):
                # Beside a virtual object, whose pixels hold no real samples, the real passes'
                # reach is cut to what the other side reaches (the virtual kind's centres hold
                # every pixel without real samples).
                reaches = (
                    symmetric_reaches(grid, holds, s.max_radius_px, region["virtual"])
                    if kind == "real"
                    else [s.max_radius_px] * 2
                )
                # A kind on a small part of the image (the virtual objects) is filtered on the
                # rectangle around its pixels: a neighbour counts only if it holds samples of
                # the kind, so nothing outside can reach in.
                dr.eval(values, sun)  # the kinds before: evaluated once here, not again in each consumer
                window = Window.around(grid, region[kind])
                local = _Cropper(window)
                plan = KindPlan(
                    window.grid if window else grid,
                    names,
                    local(getattr(inputs, f"position_{suffix}")),
                    local(getattr(inputs, f"normal_{suffix}")),
                    local(inputs.L_glossy_expected),
                    [(local(inv2var[k]), local(falloff[k])) for k in names],
                    local(functools.reduce(dr.maximum, [sig_px[k] for k in names])),
                    local(metres_per_px),
                    local(holds),
                    local(centres),
                    [local(x) for x in reaches],
                )
                out, sun_out, reached = self._filter_kind(
                    plan,
                    {k: [local(c) for c in values[k]] for k in names},
                    {k: [local(c) for c in sun[k]] for k in names if k in sun},
                )
                values.update({k: [local.put(x, full) for x, full in zip(out[k], values[k])] for k in names})
                sun.update({k: [local.put(x, full) for x, full in zip(sun_out[k], sun[k])] for k in sun_out})
                filled[kind] = local.put(reached, holds)
        for k, part in sun.items():
            values[k] = [a + b for a, b in zip(values[k], part)]
        for k, part in SCENE_PARTS.items():
            values[k] = [a + b for a, b in zip(values[k], values[part])]
        filtered = {k: mi.Vector3f(*values[k]) for k in AOV_BUFFERS}  # L_glossy_free is used up
        # The composite's coverage: the pooled one where each kind it needs has values.
        complete = ((cover == 0) | filled["real"]) & ((cover == 1) | filled["virtual"])
        filtered["M"] = dr.select(complete, cover, m)
        with section(profile, "filter.merge"):
            filtered = evaluate(filtered)
        return filtered, sig_px

    def _filter_kind(self, plan: KindPlan, values: dict, sun: dict):
        """One kind's buffers through demodulation, the two passes and the fill: ``values``,
        ``sun``: per buffer the filtered part and the sun's (3 mi.Float each, on
        ``plan.grid``). Returns (the filtered values, the sun parts with the centres without
        samples filled, whether each pixel holds samples or was filled)."""
        s = self.settings
        grid, names, holds, centres = plan.grid, plan.names, plan.holds, plan.centres
        cam = kernel_vector(self.camera_pos)
        # Each pixel's depth along its ray (m) and normal, packed in one word: 0 where it is
        # neither a centre nor holds a sample of this kind, doubled at a centre that holds
        # none (``passes.centre_surface``); either fails the neighbours' depth test.
        depth = dr.norm(plan.position - cam)
        surface = pack_surface(dr.select(holds, depth, dr.select(centres, 2.0 * depth, 0.0)), plan.normal)
        taps = mi.Int32(dr.minimum(dr.ceil(s.radius_in_sigmas * plan.sigma), s.max_radius_px))
        # Per pass, cut to the symmetric reach (one per axis), down to symmetric_min_taps: a
        # one-sided kernel beside a virtual object averages only the side away from it, where
        # a contact shadow is lighter.
        taps = [dr.minimum(taps, dr.maximum(reach, s.symmetric_min_taps)) for reach in plan.reaches]
        dr.eval(surface, taps, plan.kernels, plan.metres_per_px, holds, centres)
        demodulation = evaluate(self._demodulation(plan))
        values = dict(values)
        values.update({k: [values[k][c] / d[c] for c in range(3)] for k, d in demodulation.items()})
        values = evaluate(values)
        # One scale for the kind's buffers: 5 exponent bits span 2^31, so a buffer smaller
        # than the largest loses nothing above 2^-31 of the largest's values.
        # Opaque: as a literal, every new power of two would compile new pass kernels.
        scale = dr.opaque(mi.Float, unit_scale([c for k in names for c in values[k]]))
        arrays = PassArrays(grid, names, plan.kernels, scale, centres, holds, surface, plan.metres_per_px)
        reached = dr.zeros(mi.Bool, dr.width(holds))
        for axis in (0, 1):
            values, found = separable_pass(arrays, values, taps[axis], axis, s)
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
            corrected = glossy_control_variate(plan.lobe_expected, values["L_glossy"], values["L_glossy_free"])
            values["L_glossy"] = [dr.select(holds, c, x) for c, x in zip(corrected, values["L_glossy"])]
        return values, sun, filled

    def _demodulation(self, plan: KindPlan) -> dict:
        """What each of the kind's buffers is divided by before filtering and multiplied by
        after (``demodulation.demodulators``): the direct ones by D(n), L_glossy's
        environment part and its control variate by L_glossy_expected; L_glossy's part from
        the scene (``plan.SCENE_PARTS``) is not demodulated."""
        models = {BUFFER_BANDS[name][0] for name in plan.names}
        per_model = demodulators(
            self.irradiance,
            "direct" in models,
            "glossy" in models and bool(self.lobe_bands),
            plan.normal,
            plan.lobe_expected,
        )
        return {
            name: per_model[BUFFER_BANDS[name][0]]
            for name in plan.names
            if BUFFER_BANDS[name][0] in per_model and name not in SCENE_PARTS.values()
        }


class _Cropper:
    """Arrays of the image read on a window (None: the whole image) and put back, each
    array cropped once, so that a kernel shared by buffers stays shared."""

    def __init__(self, window: Window | None):
        self.window, self.cropped = window, {}

    def __call__(self, x):
        if self.window is None or isinstance(x, (int, float)):
            return x
        if id(x) not in self.cropped:
            self.cropped[id(x)] = (x, self.window.crop(x))  # holding x: its id is not reused
        return self.cropped[id(x)][1]

    def put(self, x, full):
        """The image's array: ``x`` (on the window) inside it, ``full`` elsewhere."""
        return self.window.uncrop(x, full) if self.window else x
