"""NumPy arrays copied for Dr.Jit on a 64-byte boundary, and kernels evaluated with their
loads ahead of their stores.

An array made from NumPy maps NumPy's memory, and a kernel that reads it as vectors (or a
single element as a scalar) is compiled for the address's alignment (64 bytes or not),
which differs from one NumPy allocation to the next: a new frame's arrays would compile
the frame's kernels anew. These copies start on a 64-byte boundary, as Dr.Jit's own
arrays do, so every kernel reads them alike.

Dr.Jit's LLVM backend writes each output of a kernel with a non-temporal store as soon as
it is computed, and on some x86 CPUs (the Ice Lake Xeons of our CI class) a vector gather
issued after a pending non-temporal store waits for it to reach memory: a kernel that
interleaves its outputs with gathers pays that wait once per gather and per 16 lanes.
``evaluate`` makes every output depend on every value of the kernel, so that all gathers
precede the first store (docs/method/kernels.md has the measurements).
"""

from __future__ import annotations

import dataclasses

import drjit as dr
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


def _leaves(value, out: list) -> None:
    """The Dr.Jit arrays of one lane each inside ``value`` (dataclasses, tuples, lists, dicts
    and nested Dr.Jit arrays, e.g. mi.Color3f), appended to ``out`` in a fixed order."""
    if dataclasses.is_dataclass(value):
        for f in dataclasses.fields(value):
            _leaves(getattr(value, f.name), out)
    elif isinstance(value, (tuple, list)):
        for v in value:
            _leaves(v, out)
    elif isinstance(value, dict):
        for v in value.values():
            _leaves(v, out)
    elif isinstance(value, dr.ArrayBase) and dr.is_jit_v(value):
        if dr.depth_v(value) > 1:
            for c in value:
                _leaves(c, out)
        else:
            out.append(value)


def _rebuild(value, leaves):
    """``value`` with its arrays replaced, in ``_leaves`` order, by the next of ``leaves``."""
    if dataclasses.is_dataclass(value):
        return dataclasses.replace(
            value, **{f.name: _rebuild(getattr(value, f.name), leaves) for f in dataclasses.fields(value) if f.init}
        )
    if isinstance(value, (tuple, list)):
        return type(value)(_rebuild(v, leaves) for v in value)
    if isinstance(value, dict):
        return {k: _rebuild(v, leaves) for k, v in value.items()}
    if isinstance(value, dr.ArrayBase) and dr.is_jit_v(value):
        if dr.depth_v(value) > 1:
            return type(value)(*(_rebuild(c, leaves) for c in value))
        return next(leaves)
    return value


def _bits(x):
    """The 32 or 64 bits of a one-lane-per-entry array as an unsigned integer array."""
    if dr.is_mask_v(x):
        return dr.select(x, mi.UInt32(1), mi.UInt32(0))
    if dr.is_float_v(x):
        return dr.reinterpret_array(mi.UInt32, x)
    return x if dr.is_unsigned_v(x) and dr.itemsize_v(x) == 4 else mi.UInt32(x)


def _or_bits(x, zero):
    """``x`` (any one-lane array type) with the bits of the integer ``zero`` or-ed in: ``x``
    itself, but computed after ``zero``."""
    if dr.is_mask_v(x):
        return x | (zero != 0)
    if dr.is_float_v(x):
        return dr.reinterpret_array(type(x), dr.reinterpret_array(mi.UInt32, x) | zero)
    return x | type(x)(zero)


def evaluate(*values):
    """``dr.eval`` of ``values`` (Dr.Jit arrays, or dataclasses and tuples of them), each
    kernel's outputs written only after all of its values are computed: every output is
    or-ed with a zero that depends on all unevaluated arrays of its width. Returns
    ``values`` with their arrays replaced by the evaluated ones (bit for bit the same)."""
    leaves: list = []
    _leaves(values, leaves)
    pending = [x for x in leaves if x.state == dr.VarState.Unevaluated]
    zeros = {}
    for x in pending:
        width = dr.width(x)
        zeros[width] = _bits(x) if width not in zeros else zeros[width] | _bits(x)
    opaque_zero = dr.opaque(mi.UInt32, 0)
    zeros = {width: bits & opaque_zero for width, bits in zeros.items()}
    out = [_or_bits(x, zeros[dr.width(x)]) if x.state == dr.VarState.Unevaluated else x for x in leaves]
    dr.eval(out)
    rebuilt = _rebuild(values, iter(out))
    return rebuilt[0] if len(values) == 1 else rebuilt
