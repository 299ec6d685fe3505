"""Two-mode tracer: Algorithm 1 of the supplementary as Dr.Jit wavefront programs.

The per-pixel loops of Algorithm 1 become wavefronts: one lane per primary
(anti-aliasing) sample for lines 3-12 (``primary``), one lane per secondary sample for
lines 13-41 (``secondary``), then block reductions per pixel for line 43
(``render.buffers.accumulate``). Sampling lives in ``sampling``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ...timing import section
from ..buffers import Buffers, accumulate, scatter_to_frame
from ..device import device_copy
from ..realgeometry import RealWorld
from .primary import FOOTPRINT_SAMPLES, PrimaryHits, expected_lobe_radiance, footprint_samples, trace_primary
from .sampling import TraceSettings
from .secondary import LaneEstimates, trace_secondary

__all__ = ["FOOTPRINT_SAMPLES", "LaneEstimates", "PrimaryHits", "TraceScene", "TraceSettings", "Tiling", "trace"]


@dataclass
class TraceScene:
    """What the tracer sees: the real-world map, the virtual scene, the environment's
    sampler (``EnvTable`` or ``EnvSampler``), the real surfaces' radiance per pixel
    (L_cam / exposure, env units), a ``GlossyMap`` per Phong exponent of the scene's glossy
    materials, the map's sun luminance (None: no sun split), and how rays meet the real
    world (``realgeometry.RealWorld``; None: the screen-space march)."""

    realmap: object
    virtual: object
    env: object
    cam_radiance: object
    glossy_maps: dict
    sun_luminance: float | None = None
    real: RealWorld | None = None

    def real_world(self) -> RealWorld:
        return self.real or RealWorld(self.realmap, self.cam_radiance, None)


# Secondary lanes traced at once (a 640 x 480 frame at 16 spp is 4.9 M, so 3 tiles): a tile's
# memory is reused by the next, which spares a process's first frame most of its page faults.
MAX_WAVEFRONT_LANES = 1 << 21


@dataclass
class Tiling:
    """How a frame is traced in tiles of whole rows: ``rows`` per tile (rounded down to a
    multiple of 4, the strata's tile; None: tiles of equal height, as few as
    ``MAX_WAVEFRONT_LANES`` allows, one where the frame fits) and ``before_tile``, called
    before each tile, which may raise to abandon the frame (an interactive session's newer
    edit)."""

    rows: int | None = None
    before_tile: Callable[[], None] | None = None


def trace(
    scene: TraceScene, settings: TraceSettings, profile: dict | None = None, pixels=None, tiling: Tiling | None = None
) -> Buffers:
    """Run Algorithm 1 over ``pixels`` (row-major indices, sorted NumPy; None: the whole
    frame): the per-pixel buffers of the whole frame, as Dr.Jit arrays, the untraced pixels
    holding ``buffers.untraced`` values. The frame is traced in tiles of whole rows as
    ``tiling`` says (by default only where its wavefront would exceed
    ``MAX_WAVEFRONT_LANES``); a pixel's samples do not depend on which others are traced,
    so the result is the same. ``profile``: where given, each part's wall time (s) is added to it."""
    tiling = tiling or Tiling()
    width, n_pixels = scene.realmap.width, scene.realmap.width * scene.realmap.height
    ids = np.arange(n_pixels, dtype=np.uint32) if pixels is None else np.asarray(pixels, np.uint32)
    per_pixel = settings.aa * settings.secondary
    if pixels is None and tiling == Tiling() and n_pixels * per_pixel <= MAX_WAVEFRONT_LANES:
        return trace_pixels(scene, settings, dr.arange(mi.UInt32, n_pixels), ids, profile)
    most_rows = max(4, MAX_WAVEFRONT_LANES // (width * per_pixel))
    if tiling.rows is not None:
        rows = max(4, min(most_rows, tiling.rows) // 4 * 4)
    elif len(ids) * per_pixel <= MAX_WAVEFRONT_LANES:  # a subset that fits: one tile
        rows = scene.realmap.height
    else:  # as few tiles as the bound allows, of equal height
        tiles = -(-scene.realmap.height // most_rows)
        rows = 4 * -(-scene.realmap.height // (4 * tiles))
    tile_of = ids // (rows * width)
    frame = None
    for tile in np.unique(tile_of):
        if tiling.before_tile is not None:
            tiling.before_tile()
        chunk = ids[tile_of == tile]
        lanes = device_copy(chunk)
        frame = scatter_to_frame(trace_pixels(scene, settings, lanes, chunk, profile), lanes, n_pixels, frame)
    return frame


def trace_pixels(scene: TraceScene, settings: TraceSettings, ids, ids_numpy: np.ndarray, profile=None) -> Buffers:
    """Algorithm 1 over the pixels ``ids`` (mi.UInt32, and the same as NumPy): their buffers,
    one lane each."""
    with section(profile, "trace.primary"):
        prim = trace_primary(scene.realmap, scene.virtual, settings, ids)
        prim.lobe_expected = expected_lobe_radiance(prim, scene.glossy_maps)
    with section(profile, "trace.secondary"):
        lanes = trace_secondary(prim, scene, settings)
        if profile is not None:  # what accumulate would evaluate first
            dr.eval(lanes)
    with section(profile, "trace.footprint"):
        footprint = footprint_samples(scene.realmap, scene.virtual, settings, ids_numpy)
    with section(profile, "trace.reduce"):
        return accumulate(prim, lanes, settings.aa, settings.secondary, footprint)
