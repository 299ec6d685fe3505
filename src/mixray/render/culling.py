"""Influence culling: trace only the pixels where a virtual object can change the picture.

A real pixel's composite is L_cam E_rv / E_r. A virtual object inside the cone of solid
angle Omega it subtends from the pixel's surface point changes that pixel's irradiance by
at most |dE| <= Omega cos_max max(L_block, L_out): it can block at most the brightest
radiance arriving through the cone (the environment's there, or a real surface's), and it
can send back at most the radiance it leaves with (k_d E_max / pi, the tracer's diffuse
shading of a virtual hit), cos_max the largest cosine with the normal inside the cone.
The composite L_cam E_rv / E_r then changes by at most L_cam |dE| / E_r. E_r, the tracer's
real-only irradiance, does not depend on the virtual objects: a lower bound of it comes
from one unculled frame of the capture (``real_irradiance_lower``), traced once and kept
for every later frame and edit of it. A pixel is culled where the change's bound is below
``max(tolerance L_cam, floor)`` in every channel. The culled pixels keep
their plate (matte 1); the traced region is the influence region dilated by the filter's
reach, so every pixel the composite takes from the tracer is filtered over traced
neighbours alone. Bounding spheres of the objects' boxes make the bound conservative.
docs/method/culling.md gives the derivation and the measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IRRADIANCE_WINDOW_PX = 5  # the lower bound of E_r: its minimum over this window of pixels ...
IRRADIANCE_MARGIN = 0.5  # ... times this, for the noise of its one 16-spp frame
CONE_LEVELS_DEG = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0, 96.0, 180.0)
_GRID_ROWS = 64  # the cone table's lat-long rows (2.8-degree texels)


@dataclass
class CullSettings:
    """``tolerance``: the largest composite change culling may cause, as a fraction of the
    plate (0.2 % is below one 8-bit sRGB step at every level); ``floor``: the same in camera
    units where the plate is dark (1.5e-4: half the smallest 8-bit sRGB step, 1 / (255 x
    12.92)); ``enabled``: off by default, as on the bundled and eval scenes it culls 1-4 %
    of the pixels, less than its own cost (docs/method/culling.md)."""

    enabled: bool = False
    tolerance: float = 0.002
    floor: float = 1.5e-4


class ConeRadiance:
    """The largest environment radiance (max over channels, env units) inside a cone of
    half-angle beta about a world direction, tabulated per ``CONE_LEVELS_DEG`` on the
    map's lat-long grid pooled to about 64 x 128 texels (max per texel): each entry is the max
    over the (theta, phi) box that bounds the cap of its angle plus one texel diagonal
    about the texel centre, so a lookup at the texel nearest to a direction bounds the cone
    about that direction."""

    def __init__(self, environment):
        from scipy import ndimage  # here, not at import: a frame without culling needs no SciPy

        radiance = environment.radiance.max(axis=2)
        fy, fx = max(1, radiance.shape[0] // _GRID_ROWS), max(1, radiance.shape[1] // (2 * _GRID_ROWS))
        rows, cols = radiance.shape[0] // fy, radiance.shape[1] // fx  # a smaller map is used as is
        pooled = radiance[: rows * fy, : cols * fx].reshape(rows, fy, cols, fx).max(axis=(1, 3))
        self.rows, self.cols = rows, cols
        texel = np.pi / rows  # angular height of a texel (its width at the equator too)
        theta = (np.arange(rows) + 0.5) * texel
        self.levels = np.empty((len(CONE_LEVELS_DEG), rows, cols))
        for k, level in enumerate(CONE_LEVELS_DEG):
            beta = np.radians(level) + np.sqrt(2) * texel  # the cone grown by a texel diagonal
            for r in range(rows):
                band = pooled[max(0, int((theta[r] - beta) / texel)) : int(np.ceil((theta[r] + beta) / texel)) + 1]
                sin_lat = np.sin(theta[r])
                # The cap's phi half-width at its centre latitude bounds it (the whole row near a pole).
                half = np.pi if beta >= min(theta[r], np.pi - theta[r]) else np.arcsin(min(1.0, np.sin(beta) / sin_lat))
                width = cols if half >= np.pi else 2 * int(np.ceil(half / (2 * np.pi / cols))) + 1
                row = band.max(axis=0)
                self.levels[k, r] = row.max() if width >= cols else ndimage.maximum_filter1d(row, width, mode="wrap")
        self.levels = self.levels.reshape(len(CONE_LEVELS_DEG), -1)
        self.env_to_world = np.asarray(environment.env_to_world, np.float64)
        self.max = float(pooled.max())

    def __call__(self, d_world: np.ndarray, beta_deg: np.ndarray) -> np.ndarray:
        """Upper bound of the radiance inside cones about unit ``d_world`` (N x 3) of
        half-angles ``beta_deg`` (N): the nearest texel's entry of the first level that
        covers beta."""
        d = d_world @ self.env_to_world  # to the environment frame (rows: R^T d)
        v = np.arccos(np.clip(-d[:, 1], -1.0, 1.0)) / np.pi  # inverse of latlong_to_direction
        u = np.arctan2(d[:, 0], d[:, 2]) / (2 * np.pi) + 0.5
        rows, cols = self.rows, self.cols
        texel = np.minimum((v * rows).astype(int), rows - 1) * cols + (u * cols).astype(int) % cols
        level = np.minimum(np.searchsorted(CONE_LEVELS_DEG, beta_deg), len(CONE_LEVELS_DEG) - 1)
        return self.levels[level, texel]


@dataclass
class CullRegion:
    """``influence`` (H x W bool): pixels whose composite comes from the tracer;
    ``traced``: the row-major indices of the pixels traced (influence dilated by the filter's
    reach, sorted)."""

    influence: np.ndarray
    traced: np.ndarray

    @property
    def culled_fraction(self) -> float:
        return float(1.0 - self.influence.mean())


@dataclass
class CullInputs:
    """What the bound reads: the real surface (world points and unit normals, H x W x 3,
    metres), the plate (H x W x 3 camera units), a lower bound of the tracer's real-only
    irradiance E_r (H x W x 3, env units x sr; ``real_irradiance_lower``), the brightest
    real radiance (env units), the environment's cone table and largest unoccluded
    irradiance (env units x sr), the objects' bounding spheres (centres K x 3, radii K,
    metres) with their largest diffuse albedo (K), and their screen footprint (H x W bool)."""

    position: np.ndarray
    normal: np.ndarray
    plate: np.ndarray
    irradiance_lower: np.ndarray
    real_radiance_max: float
    cones: ConeRadiance
    irradiance_max: float
    spheres: tuple[np.ndarray, np.ndarray, np.ndarray]
    footprint: np.ndarray


def irradiance_bound(inputs: CullInputs) -> np.ndarray:
    """Per pixel (H x W), the bound on |dE| (env units x sr) all objects together can cause."""
    h, w = inputs.footprint.shape
    p = inputs.position.reshape(-1, 3).astype(np.float64)
    n = inputs.normal.reshape(-1, 3).astype(np.float64)
    total = np.zeros(h * w)
    for centre, radius, albedo in zip(*inputs.spheres):
        d = centre - p
        dist = np.linalg.norm(d, axis=1)
        inside = dist <= radius
        d_hat = d / np.maximum(dist, 1e-12)[:, None]
        beta = np.arcsin(np.clip(radius / np.maximum(dist, 1e-12), 0.0, 1.0))
        omega = 2 * np.pi * (1 - np.cos(beta))
        theta = np.arccos(np.clip(np.sum(n * d_hat, axis=1), -1.0, 1.0))
        cos_max = np.cos(np.clip(theta - beta, 0.0, np.pi / 2))
        seen = ~inside & (theta - beta < np.pi / 2)
        block = np.zeros(h * w)
        block[seen] = np.maximum(inputs.cones(d_hat[seen], np.degrees(beta[seen])), inputs.real_radiance_max)
        out = albedo * inputs.irradiance_max / np.pi
        total += np.where(inside, np.inf, omega * cos_max * np.maximum(block, out))
    return total.reshape(h, w)


def cull_region(inputs: CullInputs, settings: CullSettings, reach_px: int) -> CullRegion:
    """The influence region (bound above the tolerance, or on the objects' footprint) and
    the traced pixels: it dilated by ``reach_px`` (the filter's reach) in a square."""
    from scipy import ndimage

    relative = irradiance_bound(inputs)[..., None] / np.maximum(inputs.irradiance_lower, 1e-30)
    change = inputs.plate * relative  # camera units, per channel
    allowed = np.maximum(settings.tolerance * inputs.plate, settings.floor)
    influence = (change > allowed).any(axis=2) | inputs.footprint
    traced = (
        ndimage.binary_dilation(influence, np.ones((2 * reach_px + 1,) * 2, bool)) if influence.any() else influence
    )
    return CullRegion(influence, np.flatnonzero(traced).astype(np.uint32))


def real_irradiance_lower(e_r: np.ndarray) -> np.ndarray:
    """A lower bound (H x W x 3, env units x sr) of the tracer's real-only irradiance from
    one unculled 16-spp frame's E_r = E_dir_r + E_ind_r (H x W x 3): its minimum over
    ``IRRADIANCE_WINDOW_PX`` pixels square, times ``IRRADIANCE_MARGIN``."""
    from scipy import ndimage

    window = (IRRADIANCE_WINDOW_PX, IRRADIANCE_WINDOW_PX, 1)
    return IRRADIANCE_MARGIN * ndimage.minimum_filter(e_r, size=window, mode="nearest")


def full_region(shape_hw) -> CullRegion:
    """No culling: every pixel traced and taken from the tracer."""
    return CullRegion(np.ones(shape_hw, bool), np.arange(shape_hw[0] * shape_hw[1], dtype=np.uint32))
