"""What the filter stage filters, and how: per buffer its band model, occluder slopes and
surface kind (from the buffer registry), the pairs and parts filtered together or apart,
and the stage's settings."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..buffers import REGISTRY

# buffer -> (band model, occluder-slope buffer, surface kind), in registry order.
BUFFER_BANDS = {spec.name: (spec.band, spec.slope, spec.kind) for spec in REGISTRY if spec.band is not None}
# L_glossy's part reflected from the scene is filtered apart and not demodulated: it does not
# follow the environment's reflection that the rest is divided by.
SCENE_PARTS = {"L_glossy": "L_glossy_scene"}
# What the stage hands on: every filtered buffer but L_glossy_free, the control variate it
# uses up, and the parts merged back (their bands and sigmas are L_glossy's).
AOV_BUFFERS = tuple(k for k in BUFFER_BANDS if k != "L_glossy_free" and k not in SCENE_PARTS.values())
# Real pairs share one kernel: the composite uses the matte E_rv / E_r, whose noise largely
# cancels (the same rays) only if one kernel filters both.
PAIRS = (("E_dir_r", "E_dir_rv"), ("E_ind_r", "E_ind_rv"))
# Where the map has a sun, the direct buffers' part from it (the tracer's E_sun_*) is left
# unfiltered and E_dir_* - E_sun_* is filtered on the rest's band.
SUN_BUFFERS = {"E_dir_r": "E_sun_r", "E_dir_rv": "E_sun_rv", "E_dir_v": "E_sun_v"}
# The tracer buffers the stage reads besides those above and their slope buffers.
SURFACE_BUFFERS = (
    "M",
    "real_fraction",
    "position",
    "normal",
    "position_r",
    "normal_r",
    "position_v",
    "normal_v",
    "phong_exponent",
    "L_glossy_expected",
)


@dataclass
class FilterSettings:
    width_factor: float = 5.0  # c in sigma = c / Omega
    max_radius_px: int = 10
    radius_in_sigmas: float = 2.0
    normal_cos: float = math.cos(math.radians(40.0))  # neighbours' normals within this angle
    normal_width: float = 1.0  # k: the normal kernel's standard deviation is k / B_n (rad)
    normal_width_glossy: float = 0.5
    depth_tolerance: float = 0.05  # relative
    symmetric_min_taps: int = 3  # the least reach a pass's one-sided cut leaves (``PixelGrid.symmetric_reach``)
    bf: float = 2.0  # band of the clamped cosine, fourier.bf_cosine()
    calibrated_spp: float = 16.0  # samples per pixel width_factor was set at: more narrow the kernel (accumulation)
