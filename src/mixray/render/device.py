"""NumPy arrays copied for Dr.Jit, on a 64-byte boundary.

An array made from NumPy maps NumPy's memory, and a kernel that reads it as vectors (or a
single element as a scalar) is compiled for the address's alignment (64 bytes or not),
which differs from one NumPy allocation to the next: a new frame's arrays would compile
the frame's kernels anew. These copies start on a 64-byte boundary, as Dr.Jit's own
arrays do, so every kernel reads them alike.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

ALIGNMENT_BYTES = 64


def device_copy(values: np.ndarray, dtype=None):
    """The NumPy ``values``, flattened, as a ``dtype`` array (mi.Float, mi.UInt32 (the
    default) or mi.UInt64) over a copy of them that starts on a 64-byte boundary."""
    dtype = dtype or mi.UInt32
    numpy_type = {mi.Float: np.float32, mi.UInt32: np.uint32, mi.UInt64: np.uint64}[dtype]
    values = np.asarray(values, numpy_type).ravel()
    buffer = np.empty(values.nbytes + ALIGNMENT_BYTES, np.uint8)
    start = -buffer.ctypes.data % ALIGNMENT_BYTES
    host = buffer[start : start + values.nbytes].view(values.dtype)
    host[:] = values
    return dtype(host)


def device_vectors(values: np.ndarray, kind=None):
    """The rows of ``values`` (N x 3, float) as a ``kind`` (default mi.Vector3f: or
    mi.Point3f, mi.Color3f) of N lanes, over 64-byte-aligned copies."""
    kind = kind or mi.Vector3f
    columns = np.asarray(values, np.float32).reshape(-1, 3)
    return kind(*(device_copy(columns[:, c], mi.Float) for c in range(3)))
