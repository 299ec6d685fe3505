"""Index arithmetic of the filter's kernels: the image as a flat Dr.Jit array (one lane per
pixel, row-major), the blocks of pixels a separable pass gives each lane, and rectangular
windows of the image."""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np


class PixelGrid:
    """Index arithmetic for an H x W image stored row-major as flat Dr.Jit arrays (one
    lane per pixel): the neighbour k pixels along an axis, box filters, conversions."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width
        # The sizes as kernel parameters, not literals: a new window size compiles no new kernel.
        self.h, self.w = dr.opaque(mi.Int32, height), dr.opaque(mi.Int32, width)
        index = dr.arange(mi.Int32, height * width)
        self.coords = (index % self.w, index // self.w)  # (column, row)
        self.index = index

    def neighbour(self, k: int, axis: int, clamp: bool = False):
        """(flat index of the pixel k steps along ``axis`` (0: along a row, 1: along a
        column), whether it lies inside the image); ``clamp`` moves outside ones to the edge."""
        extent, step = (self.w, 1) if axis == 0 else (self.h, self.w)
        c = self.coords[axis] + k
        inside = (c >= 0) & (c < extent)
        if clamp:
            c = dr.clip(c, 0, extent - 1)
        return mi.UInt32(self.index + (c - self.coords[axis]) * step), inside

    def symmetric_reach(self, holds, axis: int, limit: int):
        """Per pixel, how far (pixels, mi.Int32, at most ``limit``) the pixels holding samples
        (``holds``, mi.Bool) run unbroken along ``axis`` on both sides: the smaller of the two
        runs, the image's edge not ending one (past it there is no surface to skew towards)."""
        runs = []
        for side in (1, -1):
            alive, run = dr.full(mi.Bool, True, dr.width(holds)), mi.Int32(0)
            for k in range(1, limit + 1):
                j, inside = self.neighbour(side * k, axis)
                alive &= ~inside | dr.gather(mi.Bool, holds, j, inside)
                run += dr.select(alive, 1, 0)
            runs.append(run)
        return dr.minimum(*runs)

    def coarse(self, stride: int):
        """(the grid of every ``stride``-th pixel per axis, per coarse pixel the flat indices
        of the stride x stride pixels of its block (clamped to the image; the first its
        top-left), per pixel its block's coarse index)."""
        coarse = PixelGrid(-(-self.height // stride), -(-self.width // stride))
        col, row = coarse.coords
        sources = [
            mi.UInt32(dr.minimum(row * stride + dy, self.h - 1) * self.w + dr.minimum(col * stride + dx, self.w - 1))
            for dy in range(stride)
            for dx in range(stride)
        ]
        col, row = self.coords
        return coarse, sources, mi.UInt32((row // stride) * coarse.w + col // stride)

    def box(self, arrays: list, size: int) -> list:
        """Means over size x size pixels of each array (odd size; edges repeat the border, as
        scipy.ndimage.uniform_filter's mode "nearest", exactly so for a prime size); one kernel
        per axis and factor for all. A size that factors, a b, is a box of a then one of b at
        stride a (9 = 3 x 3: 6 reads per pixel and axis instead of 9)."""
        factor = next((f for f in range(3, int(math.isqrt(size)) + 1, 2) if size % f == 0), size)
        stride = 1
        for part in (factor, size // factor) if factor < size else (size,):
            for axis in (0, 1):
                dr.eval(arrays)
                offsets = [self.neighbour(k * stride, axis, clamp=True)[0] for k in range(-(part // 2), part // 2 + 1)]
                arrays = [sum(dr.gather(type(x), x, j) for j in offsets) / part for x in arrays]
            stride *= part
        return arrays

    def to_drjit(self, a: np.ndarray):
        """H x W -> mi.Float, H x W x 3 -> mi.Vector3f (one lane per pixel)."""
        flat = mi.Float(np.ascontiguousarray(a, np.float32).ravel())
        if a.ndim == 3:
            return dr.gather(mi.Vector3f, flat, mi.UInt32(self.index))
        return flat

    def to_numpy(self, x) -> np.ndarray:
        """Inverse of ``to_drjit``."""
        if dr.depth_v(x) > 1:
            return np.asarray(dr.ravel(x), np.float32).reshape(self.height, self.width, 3)
        return np.asarray(x, np.float32).reshape(self.height, self.width)


# A kind whose blocks with a centre are more than this share of all is filtered over all.
DENSE_ABOVE = 0.5


# Pixels per lane in the separable passes (``PassBlocks``): one neighbour's gathers and
# decoding serve this many centres (docs/method/filter.md).
PASS_BLOCK = 4


class PassBlocks:
    """The pixels of one separable pass in blocks of ``size`` consecutive pixels along its
    axis, one lane per block that holds a centre (``centres``, mi.Bool per pixel).
    Along rows the blocks of a row are consecutive lanes; along columns, a row of blocks is:
    either way neighbouring lanes read neighbouring memory."""

    def __init__(self, grid: PixelGrid, axis: int, size: int, centres):
        self.grid, self.axis, self.size = grid, axis, size
        self.extent, self.stride = (grid.width, 1) if axis == 0 else (grid.height, grid.width)
        self.per_line = -(-self.extent // size)
        # Kernel parameters (see PixelGrid): the Python ints above size the arrays.
        self.extent_v, self.stride_v = (grid.w, 1) if axis == 0 else (grid.h, grid.w)
        self.per_line_v = dr.opaque(mi.Int32, self.per_line)
        count = (grid.height if axis == 0 else grid.width) * self.per_line
        # Which blocks hold a centre: per pixel, its block (``block_of``).
        block, _ = self.block_of(grid.index)
        holds = dr.zeros(mi.UInt32, count)
        dr.scatter(holds, 1, mi.UInt32(block), centres)
        self.lanes = mi.Int32(dr.compress(holds > 0))
        # Mostly holding (the real kind): every block is a lane, so that along rows (when the
        # blocks tile them) the lanes' results lie in pixel order and need no gather to place.
        self.dense = dr.width(self.lanes) > DENSE_ABOVE * count
        if self.dense:
            self.lanes = dr.arange(mi.Int32, count)
        self.in_pixel_order = self.dense and axis == 0 and grid.width % size == 0
        # Each block's lane (for ``place``; 0 for a block without one, whose pixels are no
        # centres and keep their values); dense, the block itself.
        self.slot = None
        if not self.dense:
            self.slot = dr.zeros(mi.UInt32, count)
            dr.scatter(self.slot, dr.arange(mi.UInt32, dr.width(self.lanes)), mi.UInt32(self.lanes))
        if axis == 0:
            line, b = self.lanes // self.per_line_v, self.lanes % self.per_line_v
            self.line_start = line * grid.w
        else:
            b, line = self.lanes // grid.w, self.lanes % grid.w
            self.line_start = line
        self.first = b * size  # the lane's first pixel's coordinate along the axis
        dr.eval(self.slot, self.line_start, self.first)

    def block_of(self, index):
        """(block, position in it) of the pixels ``index`` (mi.Int32, flat)."""
        col, row = index % self.grid.w, index // self.grid.w
        if self.axis == 0:
            return row * self.per_line_v + col // self.size, col % self.size
        return (row // self.size) * self.grid.w + col, row % self.size

    def pixel(self, p: int):
        """(flat index of each lane's pixel p, mi.UInt32, the block's last where it runs past
        the image's edge; whether it exists)."""
        c = self.first + p
        exists = c < self.extent_v
        return mi.UInt32(self.line_start + dr.minimum(c, self.extent_v - 1) * self.stride_v), exists

    def neighbour(self, w):
        """(flat index of the pixel w along the axis from each lane's first pixel, its own
        first pixel where that lies outside the image; whether it lies inside)."""
        c = self.first + w
        inside = (c >= 0) & (c < self.extent_v)
        return mi.UInt32(self.line_start + dr.select(inside, c, self.first) * self.stride_v), inside

    def place(self, results: list) -> list:
        """Full-size arrays from per-lane results, each a list of ``size`` arrays (one value
        per lane for each of the block's pixels): each pixel of a lane's block gets its own
        value, the others 0. One packet scatter per result (a lane's values are consecutive),
        all in one kernel, then one gather each, left lazy."""
        n = dr.width(self.lanes)
        flats = []
        for per_pixel in results:
            flat = dr.zeros(type(per_pixel[0]), n * self.size)
            packet = mi.ArrayXu if isinstance(per_pixel[0], mi.UInt32) else mi.ArrayXf
            dr.scatter(flat, packet(*per_pixel), dr.arange(mi.UInt32, n))
            flats.append(flat)
        dr.eval(flats)
        if self.in_pixel_order:
            return flats
        block, p = self.block_of(self.grid.index)
        lane = mi.UInt32(block) if self.slot is None else dr.gather(mi.UInt32, self.slot, mi.UInt32(block))
        index = lane * self.size + mi.UInt32(p)
        return [dr.gather(type(f), f, index) for f in flats]


class Window:
    """A rectangle of the image as a PixelGrid of its own: ``crop`` reads an image's array
    on it, ``uncrop`` puts one back."""

    def __init__(self, grid: PixelGrid, row0: int, col0: int, height: int, width: int):
        self.grid = PixelGrid(height, width)
        col, row = self.grid.coords
        row0, col0 = dr.opaque(mi.Int32, row0), dr.opaque(mi.Int32, col0)  # kernel parameters
        self.index = mi.UInt32((row0 + row) * grid.w + col0 + col)  # each window pixel's in the image
        col, row = grid.coords[0] - col0, grid.coords[1] - row0
        h, w = self.grid.h, self.grid.w
        self.inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        self.back = mi.UInt32(dr.select(self.inside, row * w + col, 0))

    @classmethod
    def around(cls, grid: PixelGrid, mask, margin: int = 0) -> Window | None:
        """The smallest window holding the pixels ``mask`` (mi.Bool, some true) and those
        within ``margin`` pixels of them along rows and columns, or None where it would cover
        more than DENSE_ABOVE of the image."""
        m = np.asarray(mask, bool).reshape(grid.height, grid.width)
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        row0, col0 = max(int(rows[0]) - margin, 0), max(int(cols[0]) - margin, 0)
        h, w = min(int(rows[-1]) + 1 + margin, grid.height) - row0, min(int(cols[-1]) + 1 + margin, grid.width) - col0
        if h * w > DENSE_ABOVE * grid.height * grid.width:
            return None
        return cls(grid, row0, col0, h, w)

    def crop(self, x):
        return dr.gather(type(x), x, self.index)

    def uncrop(self, x, outside):
        """The image's array: ``x`` (on the window) inside it, ``outside`` elsewhere."""
        return dr.select(self.inside, dr.gather(type(x), x, self.back), outside)
