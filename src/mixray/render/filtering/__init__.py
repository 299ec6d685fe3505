"""Bandwidth + filter stage: the Fourier-derived axis-aligned filter (``stage``), its bands,
demodulation, pixel grid, packing and passes."""

from .bands import filtered_direct_light
from .demodulation import GlossyMap, IrradianceMap, glossy_map
from .passes import FILL_RADIUS_PX
from .plan import FilterSettings
from .stage import AxisAlignedFilter

__all__ = [
    "FILL_RADIUS_PX",
    "AxisAlignedFilter",
    "FilterSettings",
    "GlossyMap",
    "IrradianceMap",
    "filtered_direct_light",
    "glossy_map",
]
