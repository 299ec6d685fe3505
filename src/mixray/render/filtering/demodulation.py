"""Demodulation: what the filter divides a buffer by before its passes and multiplies it
by after, the same quantity with nothing in the way, tabulated once per map.

* Direct buffers: D(n), the table's irradiance on an unoccluded surface of normal n
  (``IrradianceMap``): what is left is the occluders' effect, which a neighbour's turned
  normal no longer changes.
* L_glossy's environment part and its control variate: the control variate's own
  expectation k_s n . V(r) (``GlossyMap``, per pixel the tracer's ``L_glossy_expected``):
  the environment's reflection is taken out, its occlusion is left, and the demodulated
  control variate averages to exactly 1 under any kernel.
"""

from __future__ import annotations

import functools

import drjit as dr
import mitsuba as mi
import numpy as np

from ...io.cache import disk_cached
from ..environment import LUMINANCE, Environment, EnvTable, latlong_to_direction

# The demodulators are floored at this fraction of their largest value: a map that is black
# on one side gives ~0 there, and the demodulated noise would be unbounded.
DEMODULATION_FLOOR = 1e-3


class DirectionGrid:
    """The layout of a function of world direction tabulated on ``rows`` x 2 ``rows`` texel
    centres over (theta = acos(d_z), phi = atan2(d_y, d_x)) and looked up bilinearly (phi
    wraps)."""

    def __init__(self, rows: int):
        self.rows, self.cols = rows, 2 * rows

    def directions(self) -> np.ndarray:
        """The texel centres' world unit directions, (rows * cols) x 3, row-major."""
        theta = (np.arange(self.rows) + 0.5) / self.rows * np.pi
        phi = (np.arange(self.cols) + 0.5) / self.cols * 2 * np.pi - np.pi
        t, p = np.meshgrid(theta, phi, indexing="ij")
        return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)

    def bilinear(self, d) -> list:
        """The four texels around world unit directions (mi.Vector3f) with their bilinear
        weights: [(texel index, weight)], for lookups in any table of this grid's layout."""
        x = (dr.atan2(d.y, d.x) + np.pi) / (2 * np.pi) * self.cols - 0.5
        y = dr.acos(dr.clip(d.z, -1.0, 1.0)) / np.pi * self.rows - 0.5
        x0, y0 = dr.floor(x), dr.floor(y)
        tx, ty = x - x0, y - y0
        cols = [(mi.UInt32((mi.Int32(x0) + k + self.cols) % self.cols), w) for k, w in ((0, 1 - tx), (1, tx))]
        rows = [(mi.UInt32(dr.clip(mi.Int32(y0) + k, 0, self.rows - 1)), w) for k, w in ((0, 1 - ty), (1, ty))]
        return [(r * self.cols + c, wr * wc) for r, wr in rows for c, wc in cols]


class IrradianceMap(DirectionGrid):
    """D(n): the irradiance (env radiance units x sr) the environment table delivers to a
    surface of world normal n with nothing in the way, the expectation of the tracer's
    direct estimator for an unoccluded pixel, tabulated once per map: each of 32 x 64 normals
    holds the table's mean of L cos / pdf (5.6-degree spacing, far below the clamped
    cosine's smoothness)."""

    def __init__(self, table: EnvTable, sun_luminance: float | None = None):
        """``sun_luminance``: where given, only the entries below it count (the rest of a map
        whose sun the tracer returns apart)."""
        super().__init__(32)
        dirs, radiance, pdf = table.to_numpy()
        counted = (radiance @ LUMINANCE < (np.inf if sun_luminance is None else sun_luminance))[:, None]
        values = np.maximum(self.directions() @ dirs.T, 0.0) @ (radiance * counted / pdf[:, None]) / table.size
        self.max = float(values.max())
        self.values = mi.Float(values.astype(np.float32).ravel())  # texels in ``directions`` order

    def __call__(self, n):
        """D(n) (mi.Color3f) for world unit normals (mi.Vector3f)."""
        return sum(w * dr.gather(mi.Color3f, self.values, i) for i, w in self.bilinear(n))


class GlossyMap(DirectionGrid):
    """V(r): the first moment of the radiance (env units) a modified-Phong lobe of exponent n
    about the mirror direction r gathers from the environment with nothing in the way,
    (n + 2) / (2 pi) integral of L(w) max(0, w . r)^n w dw (one grid per world axis),
    tabulated once per map and exponent on 64 x 128 directions from the map averaged to
    64 x 128 texels: the 2.8-degree spacing resolves lobes up to n ~ 100 (standard deviation
    ~ 1 / sqrt(n)); sharper ones get a blurrier V, still smooth.

    The radiance with the normal's cosine, the tracer's unoccluded L_glossy / k_s, is
    n . V(r) (``with_cosine``): exact while the lobe stays above the horizon, too small by the
    part of it below where it does not."""

    def __init__(self, env: Environment, exponent: float, rows: int = 64):
        super().__init__(rows)
        radiance = env.radiance
        fy, fx = max(1, radiance.shape[0] // rows), max(1, radiance.shape[1] // (2 * rows))
        h, w = radiance.shape[0] // fy, radiance.shape[1] // fx  # a smaller map is used as is
        pooled = radiance[: h * fy, : w * fx].reshape(h, fy, w, fx, 3).mean(axis=(1, 3))
        v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
        d_env = np.stack(latlong_to_direction(u.ravel(), v.ravel()), -1)
        d_world = d_env @ np.asarray(env.env_to_world).T
        solid_angle = (np.sin(np.pi * v) * (np.pi / h) * (2 * np.pi / w)).ravel()
        weighted = (pooled.reshape(-1, 3) * solid_angle[:, None]).astype(np.float32)
        d_world = d_world.astype(np.float32)
        grid = self.directions().astype(np.float32)
        # Per source direction, its weighted radiance times each world axis: one product for
        # the three moment components.
        sources = np.concatenate([weighted * d_world[:, axis : axis + 1] for axis in range(3)], axis=1)
        values = np.concatenate(
            [
                np.maximum(chunk @ d_world.T, 0.0) ** np.float32(exponent) @ sources
                for chunk in np.array_split(grid, max(1, grid.shape[0] // 1024))
            ]
        )
        values *= (exponent + 2) / (2 * np.pi)
        self.moment = [
            mi.Float(np.ascontiguousarray(values[:, 3 * axis : 3 * axis + 3], np.float32).ravel()) for axis in range(3)
        ]

    def with_cosine(self, r, n, active=True):
        """n . V(r) (mi.Color3f): the lobe's radiance about r on a surface of normal n,
        weighted by the cosine with n (r, n world unit vectors, mi.Vector3f; ``active``:
        where to look up, elsewhere 0). One set of texel weights for the three components."""
        out = mi.Color3f(0.0)
        for i, w in self.bilinear(r):
            for axis in range(3):
                out += (w * n[axis]) * dr.gather(mi.Color3f, self.moment[axis], i, active)
        return out


def demodulators(irradiance: IrradianceMap, direct: bool, glossy: bool, normal, lobe_expected):
    """Per model ("direct", "glossy") the demodulator of its buffers (mi.Color3f or
    mi.Vector3f per pixel), floored at DEMODULATION_FLOOR of its maximum: D(n) of the
    surface normals ``normal`` where ``direct``, the pixels' ``lobe_expected`` (the
    tracer's L_glossy_expected) where ``glossy``."""
    out = {}
    if direct:
        out["direct"] = dr.maximum(irradiance(normal), DEMODULATION_FLOOR * irradiance.max)
    if glossy:
        top = dr.max(functools.reduce(dr.maximum, [lobe_expected[c] for c in range(3)]))  # lazy: no sync
        floor = dr.maximum(DEMODULATION_FLOOR * top, 1e-30)  # L_glossy is 0 where its expectation is
        out["glossy"] = mi.Color3f(*(dr.maximum(lobe_expected[c], floor) for c in range(3)))
    return out


@disk_cached
def glossy_map(environment, exponent: float) -> GlossyMap:
    """``GlossyMap(environment, exponent)``, cached on disk (``io.cache``)."""
    return GlossyMap(environment, exponent)
