"""The tracer's sampling: seeded random streams, stratified and interleaved sample numbers,
sub-pixel positions, and the BRDF's importance sampling (cosine hemisphere + Phong lobe).

A pixel's 16 secondary samples are stratified, 16 strata of the environment table's CDF
for the environment sample and a 4 x 4 grid for the BRDF sample, and interleaved over 4 x 4
pixel tiles (Keller & Heidrich 2001). docs/method/tracer.md gives the figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

SEED_PRIMARY = 0x5EED_0001
SEED_SECONDARY = 0x5EED_0002
SEED_STRATA = 0x5EED_0003
SEED_FOOTPRINT = 0x5EED_0004
TILE_PX = 4  # interleaved sampling: a 4 x 4 pixel tile splits each stratum 16 ways


@dataclass
class TraceSettings:
    aa: int = 4  # primary (anti-aliasing) samples per pixel
    secondary: int = 4  # secondary samples per primary sample
    seed: int = 0
    lobe_probability: float = 0.75  # share of Phong-lobe directions on glossy virtual surfaces
    # A virtual surface's bounce light from a real pixel carries the objects' shadow on it:
    # the plate times that pixel's E_rv / E_r, from a second pass over the virtual pixels.
    shadowed_bounce: bool = True
    # A virtual indirect hit is lit by its own bounce light from the real world too (one
    # cosine-sampled ray), not by its direct light alone.
    virtual_hit_bounce: bool = True


def offset_origin(pos, n, dist):
    """Ray origin pushed off the surface along ``n``: 1 mm plus 0.1 % of the camera distance (m)."""
    return pos + n * (1e-3 + 1e-3 * dist)


def rng_stream(sample_ids, seed: int, stream: int):
    """PCG32 lanes of the stream ``stream`` for ``seed``, one per entry of ``sample_ids``
    (mi.UInt32): a sample's numbers depend on its id in the whole frame, not on which other
    samples are traced with it (tiles, culled pixels)."""
    # Opaque: a literal seed would be compiled into the kernel, one compilation per seed.
    state = dr.opaque(mi.UInt64, (int(seed) * 0x9E3779B97F4A7C15 + stream) % 2**64)
    ids = mi.UInt64(sample_ids)
    # The constructor adds the lane index to both arguments: take it back out, so that the
    # generator's state is (state + id, sequence 2 id), as for a whole frame traced at once.
    lane = mi.UInt64(dr.arange(mi.UInt32, dr.width(ids)))
    return mi.PCG32(dr.width(ids), initstate=state + ids - lane, initseq=ids + ids - lane)


def interleaved_strata(pixel, sample, n_samples: int, width: int, seed: int, rng):
    """Stratified numbers (u_env, u1, u2) on [0, 1) for each secondary sample, interleaved
    over pixel tiles.

    A pixel's ``n_samples`` samples take one stratum each, s = (sample + r_pixel) mod S; the
    16 pixels of a 4 x 4 tile take one sub-stratum each of every stratum, t = (tile slot +
    o_tile) mod 16, so a tile holds 16 S distinct strata and a filter over it averages a
    stratified estimate, while the pixel alone is stratified S ways. r_pixel and o_tile are
    uniform per frame, so every sample is uniform on [0, 1) and each pixel stays unbiased.
    u_env is 1D (the table's CDF order); (u1, u2) is a k x k grid of strata split 4 x 4 when
    S = k^2 (otherwise u1 alone is stratified).
    ``sample`` must interleave the anti-aliasing index (sample = secondary * aa + primary),
    so that one primary sample's secondaries spread over all of the CDF.
    """
    tiles = TILE_PX * TILE_PX
    row = pixel // width
    col = pixel - row * width
    tile = (row // TILE_PX) * ((width + TILE_PX - 1) // TILE_PX) + col // TILE_PX
    # One number per pixel and per tile (a hash: PCG32 offsets each lane's stream).
    key = (int(seed) * 0x9E3779B9 + SEED_STRATA) % 2**32
    r_pixel = mi.UInt32(mi.sample_tea_float32(mi.UInt32(pixel), dr.opaque(mi.UInt32, key)) * n_samples)
    o_tile = mi.UInt32(mi.sample_tea_float32(mi.UInt32(tile), dr.opaque(mi.UInt32, key ^ 0x7F4A7C15)) * tiles)
    s = (sample + dr.minimum(r_pixel, n_samples - 1)) % n_samples
    t = ((row % TILE_PX) * TILE_PX + col % TILE_PX + dr.minimum(o_tile, tiles - 1)) % tiles
    u_env = (mi.Float(s) + (mi.Float(t) + rng.next_float32()) / tiles) / n_samples
    k = int(round(np.sqrt(n_samples)))
    if k * k == n_samples:
        u1 = (mi.Float(s % k) + (mi.Float(t % TILE_PX) + rng.next_float32()) / TILE_PX) / k
        u2 = (mi.Float(s // k) + (mi.Float(t // TILE_PX) + rng.next_float32()) / TILE_PX) / k
    else:
        u1, u2 = u_env, rng.next_float32()
    one = 1.0 - 2.0**-24  # float rounding could reach 1
    return dr.minimum(u_env, one), dr.minimum(u1, one), dr.minimum(u2, one)


def subpixel_positions(pixel, sub, aa: int, width: int, rng):
    """Stratified (k x k when aa = k^2, else random) sample positions, OpenCV pixel centres."""
    row = pixel // width
    col = pixel - row * width
    k = int(round(np.sqrt(aa)))
    if k * k == aa:
        sx = mi.Float(sub % k)
        sy = mi.Float(sub // k)
        px = mi.Float(col) - 0.5 + (sx + rng.next_float32()) / k
        py = mi.Float(row) - 0.5 + (sy + rng.next_float32()) / k
    else:
        px = mi.Float(col) - 0.5 + rng.next_float32()
        py = mi.Float(row) - 0.5 + rng.next_float32()
    return px, py


def phong_lobe(wo, n, wi, exponent):
    """(cos^n(alpha) of the modified Phong lobe, alpha between wi and the mirror of wo; the mirror)."""
    r = mi.reflect(wo, n)
    return dr.power(dr.maximum(dr.dot(r, wi), 0.0), exponent), r


def sample_brdf(wo, n, exponent, lobe_prob, u1, u2, rng):
    """sample_BRDF from the numbers (u1, u2): cosine hemisphere, or with probability
    ``lobe_prob`` (chosen by a number of ``rng``) the Phong lobe (``lobe_prob=None``: a
    scene without glossy surfaces, cosine only).

    Returns (direction, mixture pdf per steradian, cos(theta) with the normal).
    """
    u_choice = rng.next_float32() if lobe_prob is not None else None
    d_cos = mi.Frame3f(n).to_world(mi.warp.square_to_cosine_hemisphere(mi.Point2f(u1, u2)))
    if lobe_prob is None:
        cos_theta = dr.dot(n, d_cos)
        return d_cos, dr.maximum(cos_theta, 0.0) / np.pi, cos_theta
    _, r = phong_lobe(wo, n, n, exponent)
    cos_alpha = dr.power(u1, 1.0 / (exponent + 1.0))
    sin_alpha = dr.sqrt(dr.maximum(1.0 - cos_alpha * cos_alpha, 0.0))
    phi = 2 * np.pi * u2
    d_lobe = mi.Frame3f(r).to_world(mi.Vector3f(sin_alpha * dr.cos(phi), sin_alpha * dr.sin(phi), cos_alpha))
    wi = dr.normalize(dr.select(u_choice < lobe_prob, d_lobe, d_cos))
    cos_theta = dr.dot(n, wi)
    return wi, brdf_pdf(wo, n, wi, exponent, lobe_prob), cos_theta


def brdf_pdf(wo, n, wi, exponent, lobe_prob):
    """Solid-angle pdf of ``sample_brdf``'s mixture (cosine hemisphere + Phong lobe) at wi."""
    lobe, _ = phong_lobe(wo, n, wi, exponent)
    return (1 - lobe_prob) * dr.maximum(dr.dot(n, wi), 0.0) / np.pi + lobe_prob * (exponent + 1) / (2 * np.pi) * lobe


def phong_specular(k_s, exponent, lobe):
    """Specular part of the modified Phong BRDF, k_s (n + 2) / (2 pi) cos^n(alpha)."""
    return k_s * ((exponent + 2) / (2 * np.pi) * lobe)
