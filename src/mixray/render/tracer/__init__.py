"""Two-mode tracer: Algorithm 1 of the supplementary as Dr.Jit wavefront programs.

The per-pixel loops of Algorithm 1 become wavefronts: one lane per primary
(anti-aliasing) sample for lines 3-12 (``primary``), one lane per secondary sample for
lines 13-41 (``secondary``), then block reductions per pixel for line 43
(``render.buffers.accumulate``). Sampling lives in ``sampling``.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ...timing import section
from ..buffers import Buffers, accumulate, scatter_to_frame
from ..realgeometry import RealWorld
from .primary import FOOTPRINT_SAMPLES, PrimaryHits, expected_lobe_radiance, footprint_samples, trace_primary
from .sampling import TraceSettings
from .secondary import LaneEstimates, trace_secondary

__all__ = ["FOOTPRINT_SAMPLES", "LaneEstimates", "PrimaryHits", "TraceScene", "TraceSettings", "trace"]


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


def trace(scene: TraceScene, settings: TraceSettings, profile: dict | None = None, pixels=None) -> Buffers:
    """Run Algorithm 1 over ``pixels`` (row-major indices, sorted NumPy; None: the whole
    frame): the per-pixel buffers of the whole frame, as Dr.Jit arrays, the untraced pixels
    holding ``buffers.untraced`` values. A pixel's samples do not depend on which others
    are traced. ``profile``: where given, each part's wall time (s) is added to it."""
    n_pixels = scene.realmap.width * scene.realmap.height
    ids = dr.arange(mi.UInt32, n_pixels) if pixels is None else mi.UInt32(np.asarray(pixels, np.uint32))
    with section(profile, "trace.primary"):
        prim = trace_primary(scene.realmap, scene.virtual, settings, ids)
        prim.lobe_expected = expected_lobe_radiance(prim, scene.glossy_maps)
    with section(profile, "trace.secondary"):
        lanes = trace_secondary(prim, scene, settings)
        if profile is not None:  # what accumulate would evaluate first
            dr.eval(lanes)
    with section(profile, "trace.footprint"):
        footprint = footprint_samples(
            scene.realmap, scene.virtual, settings, np.arange(n_pixels) if pixels is None else np.asarray(pixels)
        )
    with section(profile, "trace.reduce"):
        buffers = accumulate(prim, lanes, settings.aa, settings.secondary, footprint)
        return buffers if pixels is None else scatter_to_frame(buffers, ids, n_pixels)
