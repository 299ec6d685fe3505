"""How the separable passes read their neighbours: a pixel's surface (depth and normal)
and each colour packed into one 32-bit word each, and a fast exponential for the weights."""

from __future__ import annotations

import functools
import math

import drjit as dr
import mitsuba as mi
import numpy as np

OCTAHEDRAL_BITS = 8


def pack_surface(depth, normal):
    """A neighbour's surface as one mi.UInt32: its depth along the ray (m, mi.Float >= 0; 0
    marks a pixel without a surface of this kind) as fp16 in the low half (relative error
    <= 2^-11: a millimetre at 2 m), its unit normal (mi.Vector3f) in the high half,
    octahedral-mapped (Cigolle et al. 2014) with 8 bits per coordinate (< 1 degree, far
    inside the normal tolerance and kernels). One gather per neighbour for both."""
    rebiased = dr.minimum(depth, 65504.0) * 2.0**-112  # fp16's bits: fp32's rebiased, shifted by 13
    half = (dr.reinterpret_array(mi.UInt32, rebiased) + 0x1000) >> 13
    p = normal / dr.maximum(dr.abs(normal.x) + dr.abs(normal.y) + dr.abs(normal.z), 1e-12)
    fold = p.z < 0  # the lower hemisphere folds over the diagonals
    u = dr.select(fold, (1.0 - dr.abs(p.y)) * dr.sign(p.x), p.x)
    v = dr.select(fold, (1.0 - dr.abs(p.x)) * dr.sign(p.y), p.y)
    top = 2**OCTAHEDRAL_BITS - 1
    qu, qv = (mi.UInt32(dr.clip(dr.round((c + 1.0) * (0.5 * top)), 0, top)) for c in (u, v))
    return half | (qu << 16) | (qv << (16 + OCTAHEDRAL_BITS))


def unpack_surface(word):
    """Inverse of ``pack_surface``: (depth in m, unit normal)."""
    depth = dr.reinterpret_array(mi.Float, (word & 0xFFFF) << 13) * 2.0**112
    top = 2**OCTAHEDRAL_BITS - 1
    u = mi.Float((word >> 16) & top) * (2.0 / top) - 1.0
    v = mi.Float(word >> (16 + OCTAHEDRAL_BITS)) * (2.0 / top) - 1.0
    z = 1.0 - dr.abs(u) - dr.abs(v)
    fold = z < 0
    x = dr.select(fold, (1.0 - dr.abs(v)) * dr.sign(u), u)
    y = dr.select(fold, (1.0 - dr.abs(u)) * dr.sign(v), v)
    return depth, dr.normalize(mi.Vector3f(x, y, z))


# Colours are gathered as shared-exponent words, one 32-bit word per RGB triple: 9 bits of
# mantissa per channel (error <= 2^-9 of the pixel's largest channel, far below the Monte
# Carlo noise) are enough for a weighted mean over tens of neighbours.
MANTISSA_BITS = 9


EXPONENT_MIN = -31  # 5 exponent bits: e in [-31, 0]


def unit_scale(channels) -> float:
    """A power of two that maps the channels' largest value into [1/4, 1/2): exact to apply
    and undo, leaving one exponent of headroom for rounding up."""
    top = float(dr.max(functools.reduce(dr.maximum, channels))[0])  # one reduction, one sync
    return 1.0 if not top > 0 else 2.0 ** -(math.floor(math.log2(top)) + 2)


def _power_of_two(exponent):
    """2^exponent (mi.Int32, within fp32's normal range) as mi.Float, from its bits."""
    return dr.reinterpret_array(mi.Float, mi.UInt32(exponent + 127) << 23)


def pack_shared_exponent(rgb, scale):
    """A non-negative colour (three mi.Float), times ``scale`` (a power of two that keeps it
    below 1/2), as one mi.UInt32 per pixel: three 9-bit mantissas and a 5-bit exponent e
    shared by the channels (as OpenGL's RGB9_E5), each channel round(x 2^(9 - e)), e the
    smallest with the largest channel below 2^e. Per channel, the error is at most 2^-9 of
    the largest channel (half a step 2^(e - 9), and the largest is >= 2^(e - 1))."""
    v = [dr.maximum(c, 0.0) * scale for c in rgb]
    top = dr.maximum(dr.maximum(v[0], v[1]), v[2])
    # floor(log2 top) + 1 from the fp32 exponent bits (top = 0 or denormal: the clamp).
    e = dr.clip(mi.Int32(dr.reinterpret_array(mi.UInt32, top) >> 23) - 126, EXPONENT_MIN, 0)
    q_top = dr.round(top * _power_of_two(MANTISSA_BITS - e))
    e = dr.select(q_top >= 2**MANTISSA_BITS, e + 1, e)  # rounding carried into the next exponent
    inv_step = _power_of_two(MANTISSA_BITS - e)
    q = [mi.UInt32(dr.round(x * inv_step)) for x in v]
    return (
        q[0]
        | (q[1] << MANTISSA_BITS)
        | (q[2] << 2 * MANTISSA_BITS)
        | (mi.UInt32(e - EXPONENT_MIN) << 3 * MANTISSA_BITS)
    )


def unpack_shared_exponent_step(word):
    """``pack_shared_exponent``'s word as (the step 2^(e - 9), its three mantissas), mi.Float:
    channel = mantissa * step (still scaled). A weighted sum multiplies the weight by the step
    once instead of each channel."""
    step = _power_of_two(mi.Int32(word >> 3 * MANTISSA_BITS) + (EXPONENT_MIN - MANTISSA_BITS))
    mask = 2**MANTISSA_BITS - 1
    return step, [mi.Float((word >> (MANTISSA_BITS * i)) & mask) for i in range(3)]


def unpack_shared_exponent(word) -> list:
    """Inverse of ``pack_shared_exponent``: the three channels (mi.Float, still scaled)."""
    step, mantissas = unpack_shared_exponent_step(word)
    return [m * step for m in mantissas]


def _exp2_fraction_polynomial(degree: int = 4) -> list[float]:
    """Coefficients (highest first) of the polynomial p(t) ~ 2^t on [0, 1] of least relative
    error at Chebyshev nodes (max relative error 2.7e-6 at degree 4)."""
    t = 0.5 - 0.5 * np.cos(np.pi * (np.arange(512) + 0.5) / 512)
    design = np.vander(t, degree + 1) / np.exp2(t)[:, None]
    return [float(c) for c in np.linalg.lstsq(design, np.ones_like(t), rcond=None)[0]]


EXP2_FRACTION = _exp2_fraction_polynomial()


def fast_exp(x):
    """e^x (mi.Float) for the filter's weights, x <= 0, to a relative error of 2.7e-6 (the
    polynomial) plus 2 |x| 2^-24 (fp32 rounding of log2(e) and of x log2(e)), and <= 2^-126
    below e^-87: 2^n p(t) with x log2(e) = n + t, n = floor. Half the instructions of dr.exp
    (no special cases)."""
    y = dr.maximum(x * (1.0 / math.log(2.0)), -126.0)
    n = dr.floor(y)
    t = y - n
    p = EXP2_FRACTION[0]
    for c in EXP2_FRACTION[1:]:
        p = dr.fma(p, t, c)
    return p * _power_of_two(mi.Int32(n))
