"""Algorithm 1, lines 3-12: the surface each camera sample sees, real or virtual, and the
footprint samples that refine a virtual object's albedo and coverage."""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..camera import camera_rays, face_against
from ..device import device_copy, evaluate
from .sampling import SEED_FOOTPRINT, SEED_PRIMARY, TraceSettings, rng_stream, subpixel_positions

FOOTPRINT_SAMPLES = 16  # more camera rays per pixel over the virtual objects' screen footprint


@dataclass
class PrimaryHits:
    """Per primary sample (``aa`` lanes a pixel, row-major): the visible surface (world
    metres, unit vectors) and, where it is virtual, its material."""

    is_real: object  # mi.Bool
    pos: object  # mi.Point3f
    n: object  # mi.Vector3f, facing the camera
    wo: object  # mi.Vector3f, towards the camera
    dist: object  # mi.Float, metres along the camera ray
    k_d: object = None  # mi.Color3f diffuse albedo (virtual; 0 elsewhere)
    k_s: object = None  # mi.Color3f Phong specular albedo
    exponent: object = None  # mi.Float Phong exponent
    glossy: object = None  # mi.Bool
    object_id: object = None  # mi.UInt32, 1 + object index (virtual), 0 (real)
    pixel: object = None  # mi.UInt32, the sample's pixel (row-major index in the frame)
    lobe_expected: object = None  # mi.Color3f, ``expected_lobe_radiance``


@dataclass
class FootprintSums:
    """Per pixel, sums over its footprint samples (``footprint_samples``; all 0 outside the
    virtual objects' screen footprint)."""

    virtual: object  # mi.Float: rays that see a virtual surface
    rays: object  # mi.Float: rays cast
    k_d: object  # mi.Color3f: the virtual surface's albedo
    position_v: object  # mi.Point3f (world metres), per kind
    normal_v: object  # mi.Vector3f
    position_r: object
    normal_r: object


def visible_surface(realmap, virtual, pixel, px, py):
    """Lines 4-6 for camera rays through (px, py) of ``pixel``: the ray, its virtual hit,
    whether the real surface is nearer (also where no virtual surface was hit) and the real
    surface's (distance, position, normal)."""
    origin, direction, dir_cam_z = camera_rays(realmap.intr, realmap.cam_to_world, px, py)
    ray = mi.Ray3f(origin, direction)
    si = virtual.intersect(ray, mi.Bool(True))  # trace_primary_ray_optix
    depth_v = dr.select(si.is_valid(), si.t, dr.inf)
    real = realmap.lookup(pixel, dir_cam_z, origin, direction, mi.Bool(True))
    return ray, si, real[0] < depth_v, real


def trace_primary(realmap, virtual, settings: TraceSettings, pixels) -> PrimaryHits:
    """Lines 3-12: per primary sample of the ``pixels`` (mi.UInt32 row-major indices), the
    visible surface and whether it is real."""
    n_lanes = dr.width(pixels) * settings.aa
    lane = dr.arange(mi.UInt32, n_lanes)
    pixel = dr.gather(mi.UInt32, pixels, lane // settings.aa)
    sub = lane % settings.aa
    rng = rng_stream(pixel * settings.aa + sub, settings.seed, SEED_PRIMARY)
    px, py = subpixel_positions(pixel, sub, settings.aa, realmap.width, rng)
    ray, si, is_real, (depth_r, pos_r, n_r) = visible_surface(realmap, virtual, pixel, px, py)

    n_v = face_against(si.sh_frame.n, ray.d)
    shows_virtual = ~is_real & si.is_valid()
    k_d, k_s, exponent, glossy = virtual.material(si, shows_virtual)
    prim = PrimaryHits(
        is_real=is_real,
        pos=dr.select(is_real, pos_r, si.p),
        n=dr.select(is_real, n_r, n_v),
        wo=-ray.d,
        dist=dr.select(is_real, depth_r, si.t),
        k_d=k_d,
        k_s=k_s,
        exponent=exponent,
        glossy=glossy & ~is_real,
        object_id=dr.select(shows_virtual, virtual.object_index(si, shows_virtual) + 1, 0),
        pixel=pixel,
    )
    return evaluate(prim)


def footprint_samples(realmap, virtual, settings: TraceSettings, pixels: np.ndarray) -> FootprintSums:
    """``FOOTPRINT_SAMPLES`` more camera rays (stratified over the pixel) at every pixel of
    ``pixels`` (row-major indices, NumPy) in the virtual objects' screen footprint
    (``VirtualScene.screen_footprint``), summed per pixel, one lane per entry of ``pixels``.

    The composite factors <k_V E_v> into <k_V> <E_v> (supplementary, line 27's remark) and
    neither <k_V> nor the coverage M is filtered, so their 4-sample estimates would be the
    largest errors left on a textured object and at its silhouettes. These rays only find
    the visible surface; the pixels are chosen from the geometry, not from any sample, so
    the pooled estimates stay unbiased."""
    footprint = virtual.screen_footprint(realmap.intr, realmap.cam_to_world, realmap.shape_hw).ravel()[pixels]
    types = (
        ("virtual", mi.Float),
        ("rays", mi.Float),
        ("k_d", mi.Color3f),
        ("position_v", mi.Point3f),
        ("normal_v", mi.Vector3f),
        ("position_r", mi.Point3f),
        ("normal_r", mi.Vector3f),
    )
    out = FootprintSums(**{k: dr.zeros(t, len(pixels)) for k, t in types})
    if virtual.empty or not footprint.any():
        return out
    slots = device_copy(np.flatnonzero(footprint).astype(np.uint32))  # lanes of ``out``
    n_lanes = dr.width(slots) * FOOTPRINT_SAMPLES
    lane = dr.arange(mi.UInt32, n_lanes)
    pixel = dr.gather(mi.UInt32, device_copy(pixels[footprint].astype(np.uint32)), lane // FOOTPRINT_SAMPLES)
    sub = lane % FOOTPRINT_SAMPLES
    rng = rng_stream(pixel * FOOTPRINT_SAMPLES + sub, settings.seed, SEED_FOOTPRINT)
    px, py = subpixel_positions(pixel, sub, FOOTPRINT_SAMPLES, realmap.width, rng)
    ray, si, is_real, (_, pos_r, n_r) = visible_surface(realmap, virtual, pixel, px, py)
    virt = ~is_real & si.is_valid()
    w_v, w_r = mi.Float(virt), mi.Float(~virt)
    lanes = FootprintSums(
        virtual=w_v,
        rays=dr.full(mi.Float, 1.0, n_lanes),
        k_d=virtual.material(si, virt)[0],
        position_v=si.p * w_v,
        normal_v=face_against(si.sh_frame.n, ray.d) * w_v,
        position_r=pos_r * w_r,
        normal_r=n_r * w_r,
    )
    dr.eval(lanes)  # one kernel for all sums, not a ray cast for each
    for k, _ in types:
        total = getattr(out, k)
        dr.scatter(total, type(total)(dr.block_sum(getattr(lanes, k), FOOTPRINT_SAMPLES)), slots)
    return out


def expected_lobe_radiance(prim: PrimaryHits, glossy_maps: dict):
    """Per primary sample, what the glossy estimator averages to with nothing in the way and
    no bounce light: k_s n . V(r) (``GlossyMap.with_cosine``, the map of the sample's Phong
    exponent; 0 for other surfaces), the expectation of the filter's control variate for
    L_glossy (mi.Color3f)."""
    n = prim.n
    mirror = mi.reflect(prim.wo, n)
    out = mi.Color3f(0.0)
    for exponent, glossy in glossy_maps.items():
        mine = prim.glossy & (prim.exponent == exponent)
        out = dr.select(mine, glossy.with_cosine(mirror, n, mine), out)
    return prim.k_s * out
