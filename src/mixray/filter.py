"""Bandwidth + filter stage (the Fourier-derived axis-aligned filter).

This is the filter slot of the pipeline. Until the axis-aligned filter lands it is the
identity: buffers pass through unchanged, so the composite is plain Monte Carlo.
"""

from __future__ import annotations

import numpy as np


def filter_buffers(buffers: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Return the filtered irradiance buffers (identity stage)."""
    return dict(buffers)
