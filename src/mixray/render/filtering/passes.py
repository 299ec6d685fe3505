"""The filter's passes: the neighbour test, the two separable screen-space passes of a
kind's buffers (rows, then columns), the fill of centres only footprint samples saw, and
the symmetric reach beside a virtual object.

A neighbour counts only if it holds samples of the quantity's kind (real where M > 0,
virtual where M < 1) and, on that kind's surface, its normal is within the settings' angle
and its depth within its tolerance. Each lane of a pass filters a block of PASS_BLOCK
pixels along the pass's axis (``grid.PassBlocks``) and walks their neighbours once, so
each neighbour's gathers and decoding serve all of them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..device import evaluate
from .grid import PASS_BLOCK, PassBlocks, PixelGrid, Window
from .packing import fast_exp, pack_shared_exponent, unpack_shared_exponent_step, unpack_surface
from .plan import FilterSettings


def centre_surface(surface, holds, lanes):
    """(depth along the ray in m, unit normal) of the centres ``lanes``, read from the
    passes' ``surface`` words, where a centre that holds no sample of the kind (``holds``)
    carries its depth doubled, so that as a neighbour it fails the depth test."""
    key, nrm = unpack_surface(dr.gather(mi.UInt32, surface, lanes))
    return dr.select(dr.gather(mi.Bool, holds, lanes), key, 0.5 * key), nrm


def same_surface(key_j, nrm_j, key_i, nrm_i, tolerance, normal_cos: float):
    """Whether a neighbour (depth ``key_j`` along its ray, m, unit normal ``nrm_j``: its
    ``unpack_surface``) lies on the centre's surface (depth within ``tolerance``, m, normal
    within the angle of ``normal_cos``), with its depth difference (m) and the cosine
    between the normals. A neighbour that holds no sample of the kind (key 0 or doubled)
    fails the depth test."""
    dz = dr.abs(key_j - key_i)
    cos_ij = dr.dot(nrm_j, nrm_i)
    return (dz <= tolerance) & (cos_ij >= normal_cos), dz, cos_ij


FILL_RADIUS_PX = 2  # fill_from_neighbours' window: (2 r + 1)^2 pixels


def fill_from_neighbours(
    grid: PixelGrid, surface, holds, lanes, arrays: list, settings: FilterSettings, radius: int = FILL_RADIUS_PX
):
    """For the pixels ``lanes``, the mean of each of ``arrays`` (per-pixel mi.Float) over the
    (2 radius + 1)^2 window's pixels that hold samples of the kind (``holds``) on the same
    surface (``surface`` as the passes read it: depth within the depth tolerance, normal
    within the normal angle); and whether any did."""
    side = 2 * radius + 1
    row, col = mi.Int32(lanes // grid.w), mi.Int32(lanes % grid.w)
    key_i, nrm_i = centre_surface(surface, holds, lanes)
    tolerance = settings.depth_tolerance * key_i

    def body(k, count, *sums):
        r, c = row + k // side - radius, col + k % side - radius
        inside = (r >= 0) & (r < grid.h) & (c >= 0) & (c < grid.w)
        j = mi.UInt32(dr.select(inside, r * grid.w + c, 0))
        on_surface, _, _ = same_surface(
            *unpack_surface(dr.gather(mi.UInt32, surface, j)), key_i, nrm_i, tolerance, settings.normal_cos
        )
        w = dr.select(inside & dr.gather(mi.Bool, holds, j) & on_surface, 1.0, 0.0)
        return (k + 1, count + w, *(x + w * dr.gather(mi.Float, a, j) for x, a in zip(sums, arrays)))

    n = dr.width(lanes)
    out = dr.while_loop(
        (mi.Int32(0), dr.zeros(mi.Float, n), *(dr.zeros(mi.Float, n) for _ in arrays)),
        lambda k, *_: k < side * side,
        body,
    )
    count, sums = out[1], out[2:]
    means, count = evaluate([x / dr.maximum(count, 1.0) for x in sums], count)
    return means, count > 0


def per_array(arrays: dict, fn) -> dict:
    """{key: fn(array)}, calling ``fn`` once per distinct array object (buffers of one model
    and slope share their band array, hence their sigma and kernel)."""
    done: dict[int, object] = {}
    for a in arrays.values():
        if id(a) not in done:
            done[id(a)] = fn(a)
    return {k: done[id(a)] for k, a in arrays.items()}


def symmetric_reaches(grid: PixelGrid, holds, limit: int, around: np.ndarray) -> list:
    """Per axis, ``PixelGrid.symmetric_reach`` of the pixels ``holds`` (mi.Bool), worked out
    on the rectangle within ``limit`` pixels of ``around`` (host mask, H x W, holding at
    least the pixels that hold none; elsewhere both runs reach ``limit``): a virtual object's
    surroundings, a small part of the image."""
    if not around.any():
        return [limit, limit]
    window = Window.around(grid, around, margin=limit)
    if window is None:
        return [grid.symmetric_reach(holds, axis, limit) for axis in (0, 1)]
    local = window.crop(holds)
    return [window.uncrop(window.grid.symmetric_reach(local, axis, limit), mi.Int32(limit)) for axis in (0, 1)]


@dataclass
class PassArrays:
    """What a kind's passes read, per pixel of ``grid``: ``names[i]`` uses the kernel
    ``kernels[i]`` = (1 / (2 sigma^2) in m^-2, normal falloff f), per pixel or constant, its
    neighbours read as shared-exponent colours scaled by ``scale``; ``centres`` and
    ``holds``: whether each pixel is a centre, whether it holds samples of the kind;
    ``surface``: the depth along the ray (m) on this kind's surface (0 where the pixel is
    neither a centre nor holds a sample of the kind, doubled at a centre that holds none)
    and the normal (``packing.pack_surface``); ``step_m``: each pixel's footprint (m)."""

    grid: PixelGrid
    names: list
    kernels: list
    scale: object
    centres: object
    holds: object
    surface: object
    step_m: object


def separable_pass(arrays: PassArrays, values: dict, taps, axis: int, settings: FilterSettings):
    """One separable pass (axis 0: along rows, 1: along columns) of ``values`` (per buffer
    of ``arrays.names`` three mi.Float) for the centre pixels, each reaching ``taps``
    pixels each side. Returns (the buffers with the centres' results, whether each pixel is
    a centre that some neighbour's samples reached).

    Each lane filters the PASS_BLOCK pixels of one block along the axis (``PassBlocks``,
    only blocks with a centre): it walks the neighbours of the whole block once, and each
    neighbour's gathers (surface and colour words) and decoding serve all its pixels.
    The world distance to a neighbour k pixels away is taken as sqrt((k step)^2 + dz^2),
    dz the depth difference: exact for a plane seen at any slant to first order, and it
    spares gathering positions. The buffers are full-size arrays with the centres replaced,
    left lazy: whatever reads them next (the other pass's packing) fuses the placement."""
    s = settings
    grid, names, kernels, scale = arrays.grid, arrays.names, arrays.kernels, arrays.scale
    centres, holds, surface, step_m = arrays.centres, arrays.holds, arrays.surface, arrays.step_m
    blocks = PassBlocks(grid, axis, PASS_BLOCK, centres)
    n = dr.width(blocks.lanes)
    # Buffers of one kernel (a pair) share its weight and weight sum: fewer loop variables
    # (each is a register in the loop).
    groups: dict[tuple, list[int]] = {}
    for g, (a, f) in enumerate(kernels):
        groups.setdefault((id(a), f if isinstance(f, float) else id(f)), []).append(g)
    members = list(groups.values())
    words = evaluate([pack_shared_exponent(values[name], scale) for name in names])
    # The block's pixels: what the weights need of each centre.
    pixels = []
    for p in range(PASS_BLOCK):
        index, exists = blocks.pixel(p)
        key_i, nrm_i = centre_surface(surface, holds, index)
        pixels.append(
            dict(
                key=key_i,
                normal=nrm_i,
                tolerance=s.depth_tolerance * dr.abs(key_i),
                taps=dr.select(exists, dr.gather(mi.Int32, taps, index), -1),  # -1: no pixel, no tap
                step=dr.gather(mi.Float, step_m, index),
                kernels=[
                    (dr.gather(mi.Float, a, index), f if isinstance(f, float) else dr.gather(mi.Float, f, index))
                    for a, f in (kernels[m[0]] for m in members)
                ],
            )
        )
    reach = functools.reduce(dr.maximum, [q["taps"] for q in pixels])
    # Loop variables: per pixel of the block and group, 3 channel sums per member buffer,
    # then the weight sum.
    first = [sum(3 * len(m) + 1 for m in members[:q]) for q in range(len(members))]
    size = first[-1] + 3 * len(members[-1]) + 1

    def body(w, *acc):
        # The neighbour w pixels along the axis from the block's first pixel.
        j, inside = blocks.neighbour(w)
        key_j, nrm_j = unpack_surface(dr.gather(mi.UInt32, surface, j))
        colours = [unpack_shared_exponent_step(dr.gather(mi.UInt32, x, j)) for x in words]
        acc = list(acc)
        for p, q in enumerate(pixels):
            k = w - p  # its offset from pixel p
            on_surface, dz, cos_ij = same_surface(key_j, nrm_j, q["key"], q["normal"], q["tolerance"], s.normal_cos)
            ok = inside & on_surface & (dr.abs(k) <= q["taps"])
            lateral = mi.Float(k) * q["step"]
            d2 = dr.fma(lateral, lateral, dz * dz)
            for g, group in enumerate(members):
                a, f = q["kernels"][g]
                wgt = dr.select(ok, fast_exp(-d2 * a - f * (1.0 - cos_ij)), 0.0)
                at = p * size + first[g]
                for i, b in enumerate(group):
                    step_b, mantissas = colours[b]
                    w_step = wgt * step_b  # the word's step folded into the weight
                    for ch in range(3):
                        acc[at + 3 * i + ch] = dr.fma(w_step, mantissas[ch], acc[at + 3 * i + ch])
                acc[at + 3 * len(group)] += wgt
        return (w + 1, *acc)

    out = dr.while_loop(
        (-reach, *(dr.zeros(mi.Float, n) for _ in range(PASS_BLOCK * size))),
        lambda w, *acc: w <= reach + (PASS_BLOCK - 1),
        body,
    )[1:]
    # Per pixel of the block: the means, and a bit per group whose weights found any
    # neighbour (elsewhere the pixel keeps its own values, selected after placing).
    means = {name: [[] for _ in range(3)] for name in names}
    found = []
    for p in range(PASS_BLOCK):
        bits = mi.UInt32(0)
        for g, group in enumerate(members):
            at = p * size + first[g]
            wsum = out[at + 3 * len(group)]
            bits |= dr.select(wsum > 0, mi.UInt32(1 << g), 0)
            inv = 1.0 / dr.maximum(wsum * scale, 1e-30)
            for i, b in enumerate(group):
                for ch in range(3):
                    means[names[b]][ch].append(out[at + 3 * i + ch] * inv)
        found.append(bits)
    placed = blocks.place([found, *(x for name in names for x in means[name])])
    bits = dr.select(centres, placed[0], 0)
    group_of = {b: g for g, group in enumerate(members) for b in group}
    result = dict(values)
    result.update(
        {
            name: [
                dr.select((bits >> group_of[i]) & 1 != 0, x, v)
                for x, v in zip(placed[1 + 3 * i : 4 + 3 * i], values[name])
            ]
            for i, name in enumerate(names)
        }
    )
    return result, bits == (1 << len(members)) - 1
