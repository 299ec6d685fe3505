"""Bandwidth + filter stage: the Fourier-derived axis-aligned filter (``stage``), its bands,
demodulation, pixel grid, packing and passes."""

from .bands import filtered_direct_light
from .demodulation import GlossyMap
from .plan import FilterSettings
from .stage import AxisAlignedFilter

__all__ = ["AxisAlignedFilter", "FilterSettings", "GlossyMap", "filtered_direct_light"]
