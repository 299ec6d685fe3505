"""Two-mode tracer: Algorithm 1 of the supplementary as Dr.Jit wavefront programs.

Virtual geometry is ray traced by Mitsuba (``trace_*_optix``: Embree on CPU, OptiX on
CUDA); real geometry is ray traced in screen space against the real-world map
(``trace_ss_*``). The per-pixel loops of Algorithm 1 become two wavefronts: one lane per
primary (anti-aliasing) sample for lines 3-12, one lane per secondary sample for lines
13-41, followed by block reductions per pixel (line 43).

Estimators (E = irradiance, env radiance units; a white furnace of radiance L gives pi L):
* direct, per secondary sample: L_env cos(theta) / pdf for a table sample (lines 15-25);
  where the map has a sun, the part of it from the sun's table entries is also returned
  (``e_sun_*``), which the filter leaves unfiltered;
* indirect: L_ind cos(theta) / pdf for the BRDF-sampled direction. Diffuse surfaces use a
  cosine hemisphere (the weight is pi, as Algorithm 1's ``E += L_ind`` implies up to that
  constant); glossy virtual surfaces use a one-sample mixture, a quarter cosine, three
  quarters Phong lobe, with the mixture pdf, so both the diffuse irradiance and the glossy
  radiance stay unbiased. The lobe gets the larger share because its radiance is what
  limits a glossy object after filtering (glossy scene: a converged L_glossy takes the
  filtered composite's RMSE from 0.0059 to 0.0043, converged E_dir_v and E_ind_v only to
  0.0058); lobe shares 0.5 / 0.75 / 0.9 measured 0.00592 / 0.00573 / 0.00581 (0.5 / 0.75
  with L_glossy filtered demodulated: 0.00519 / 0.00495). Escaped indirect rays add nothing
  (environment light is counted in direct).
* a virtual indirect hit is shaded diffusely by one secondary shadow ray towards a table
  sample, tested against virtual and real geometry; a real (screen-space) hit takes its
  radiance from the camera image, L_cam / exposure.
* glossy radiance reaches the environment by both strategies, the table sample and the
  BRDF sample that escapes, combined by MIS (``glossy_radiance``); the same estimate with
  nothing in the way (``glossy_free``) and, per primary sample, its expectation
  (``expected_lobe_radiance``) are the filter's control variate for it.

Sampling: a pixel's 16 secondary samples are stratified, 16 strata of the table's CDF for
the environment sample and a 4 x 4 grid for the BRDF sample, and interleaved over 4 x 4
pixel tiles (``interleaved_strata``). Measured on the demo (24 seeds): per-pixel standard
deviation of E_dir 0.75 -> 0.48, of E_ind 0.23 -> 0.21; composite RMSE at 16 spp 0.046 ->
0.034, at 1024 spp 0.0050 -> 0.0047. The tile's joint stratification added no measurable
gain over the per-pixel one (a 4 x 4 block mean falls by the same 4x as i.i.d. pixels).
Over the virtual objects' screen footprint, 16 more camera rays per pixel find the visible
surface (``coverage_samples``): the albedo <k_V> and the coverage M are not filtered, and
their 4-sample estimates were the largest errors left on a textured object and at
silhouettes. 3 seeds, filtered composite RMSE: k_V alone desk 0.00494 -> 0.00474, sun
0.00582 -> 0.00562 (glossy, untextured, unchanged); with the coverage (the filter fills a
kind only these rays saw) desk 0.00462, glossy 0.00458 -> 0.00454, sun 0.00547; +13-15 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .buffers import accumulate
from .capture import camera_rays
from .envmap import LUMINANCE

SEED_PRIMARY = 0x5EED_0001
SEED_SECONDARY = 0x5EED_0002
SEED_STRATA = 0x5EED_0003
SEED_COVERAGE = 0x5EED_0004
COVERAGE_SAMPLES = 16  # more camera rays per pixel for <k_V> and the coverage near virtual objects
TILE_PX = 4  # interleaved sampling: a 4 x 4 pixel tile splits each stratum 16 ways


@dataclass
class TraceSettings:
    aa: int = 4  # primary (anti-aliasing) samples per pixel
    secondary: int = 4  # secondary samples per primary sample
    seed: int = 0
    lobe_probability: float = 0.75  # share of Phong-lobe directions on glossy virtual surfaces


def _offset(pos, n, dist):
    """Ray origin pushed off the surface: 1 mm plus 0.1 % of the camera distance."""
    return pos + n * (1e-3 + 1e-3 * dist)


def _rng(size: int, seed: int, stream: int):
    import mitsuba as mi
    import drjit as dr

    # Opaque: a literal seed would be compiled into the kernel, one compilation per seed.
    state = dr.opaque(mi.UInt64, (int(seed) * 0x9E3779B97F4A7C15 + stream) % 2**64)
    return mi.PCG32(size, initstate=state, initseq=mi.UInt64(dr.arange(mi.UInt32, size)))


def interleaved_strata(pixel, sample, n_samples: int, width: int, seed: int, rng):
    """Stratified numbers (u_env, u1, u2) on [0, 1) for each secondary sample, interleaved
    over pixel tiles (Keller & Heidrich 2001, interleaved sampling).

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
    import drjit as dr
    import mitsuba as mi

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
    import mitsuba as mi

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


def facing(n, d):
    """Normal ``n`` turned against the ray direction ``d``: virtual surfaces are two-sided."""
    import drjit as dr

    return dr.select(dr.dot(n, d) > 0, -n, n)


def visible_surface(realmap, virtual, pixel, px, py):
    """Lines 4-6 for camera rays through (px, py) of ``pixel``: the ray, its virtual hit,
    whether the real surface is nearer (also where no virtual surface was hit) and the real
    surface's (distance, position, normal)."""
    import drjit as dr
    import mitsuba as mi

    origin, direction, dir_cam_z = camera_rays(realmap.intr, realmap.cam_to_world, px, py)
    ray = mi.Ray3f(origin, direction)
    si = virtual.intersect(ray, mi.Bool(True))  # trace_primary_ray_optix
    depth_v = dr.select(si.is_valid(), si.t, dr.inf)
    real = realmap.lookup(pixel, dir_cam_z, origin, direction, mi.Bool(True))
    return ray, si, real[0] < depth_v, real


def trace_primary(realmap, virtual, settings: TraceSettings):
    """Lines 3-12: per primary sample, the visible surface and whether it is real."""
    import drjit as dr
    import mitsuba as mi

    n_pixels = realmap.width * realmap.height
    n_lanes = n_pixels * settings.aa
    lane = dr.arange(mi.UInt32, n_lanes)
    pixel = lane // settings.aa
    rng = _rng(n_lanes, settings.seed, SEED_PRIMARY)
    px, py = subpixel_positions(pixel, lane % settings.aa, settings.aa, realmap.width, rng)
    ray, si, is_real, (depth_r, pos_r, n_r) = visible_surface(realmap, virtual, pixel, px, py)

    n_v = facing(si.sh_frame.n, ray.d)
    k_d, k_s, exponent, glossy = virtual.material(si, ~is_real & si.is_valid())
    prim = dict(
        is_real=is_real,
        pos=dr.select(is_real, pos_r, si.p),
        n=dr.select(is_real, n_r, n_v),
        wo=-ray.d,
        dist=dr.select(is_real, depth_r, si.t),
        k_d=k_d, k_s=k_s, exponent=exponent, glossy=glossy & ~is_real,
    )
    dr.eval(prim)
    return prim


def coverage_samples(realmap, virtual, settings: TraceSettings) -> dict:
    """``COVERAGE_SAMPLES`` more camera rays (stratified over the pixel) at every pixel of
    the virtual objects' screen footprint (``VirtualScene.screen_footprint``): per pixel,
    the sums over them of ``virtual`` (rays that see a virtual surface), ``k_d`` (its
    albedo), ``position_v`` / ``normal_v`` and ``position_r`` / ``normal_r`` (world metres /
    unit, each kind's surface), and ``rays``, how many were cast (0 outside the footprint).

    Why: the composite factors <k_V E_v> into <k_V> <E_v> (supplementary, line 27's
    remark), and neither <k_V> nor the coverage M is filtered. From the 4 primary samples
    alone a texture's sub-pixel detail was the largest error left on a textured object
    (desk: the converged k_V in its place took the filtered composite's MSE from 24.3e-6 to
    21.6e-6), and M's the largest at silhouettes. These rays only find the visible
    surface; the pixels are chosen from the geometry, not from any sample, so the pooled
    estimates stay unbiased."""
    import drjit as dr
    import mitsuba as mi

    n_pixels = realmap.width * realmap.height
    footprint = virtual.screen_footprint(realmap.intr, realmap.cam_to_world, realmap.shape_hw).ravel()
    out = {k: dr.zeros(t, n_pixels) for k, t in (("virtual", mi.Float), ("rays", mi.Float), ("k_d", mi.Color3f),
                                                  ("position_v", mi.Point3f), ("normal_v", mi.Vector3f),
                                                  ("position_r", mi.Point3f), ("normal_r", mi.Vector3f))}
    if virtual.empty or not footprint.any():
        return out
    pixels = mi.UInt32(np.flatnonzero(footprint).astype(np.uint32))
    n_lanes = dr.width(pixels) * COVERAGE_SAMPLES
    lane = dr.arange(mi.UInt32, n_lanes)
    pixel = dr.gather(mi.UInt32, pixels, lane // COVERAGE_SAMPLES)
    rng = _rng(n_lanes, settings.seed, SEED_COVERAGE)
    px, py = subpixel_positions(pixel, lane % COVERAGE_SAMPLES, COVERAGE_SAMPLES, realmap.width, rng)
    ray, si, is_real, (_, pos_r, n_r) = visible_surface(realmap, virtual, pixel, px, py)
    virt = ~is_real & si.is_valid()
    w_v, w_r = mi.Float(virt), mi.Float(~virt)
    lanes = {"virtual": w_v, "rays": dr.full(mi.Float, 1.0, n_lanes), "k_d": virtual.material(si, virt)[0],
             "position_v": si.p * w_v, "normal_v": facing(si.sh_frame.n, ray.d) * w_v,
             "position_r": pos_r * w_r, "normal_r": n_r * w_r}
    dr.eval(lanes)  # one kernel for all sums, not a ray cast for each
    for k, v in lanes.items():
        dr.scatter(out[k], type(out[k])(dr.block_sum(v, COVERAGE_SAMPLES)), pixels)
    return out


def phong_lobe(wo, n, wi, exponent):
    """cos^n(alpha) of the modified Phong lobe, alpha between wi and the mirror of wo."""
    import drjit as dr
    import mitsuba as mi

    r = mi.reflect(wo, n)
    return dr.power(dr.maximum(dr.dot(r, wi), 0.0), exponent), r


def sample_brdf(wo, n, exponent, lobe_prob, u1, u2, rng):
    """sample_BRDF from the numbers (u1, u2): cosine hemisphere, or with probability
    ``lobe_prob`` (chosen by a number of ``rng``) the Phong lobe
    (``lobe_prob=None``: a scene without glossy surfaces, cosine only).

    Returns (direction, mixture pdf per steradian, cos(theta) with the normal).
    """
    import drjit as dr
    import mitsuba as mi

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
    import drjit as dr

    lobe, _ = phong_lobe(wo, n, wi, exponent)
    return (1 - lobe_prob) * dr.maximum(dr.dot(n, wi), 0.0) / np.pi + lobe_prob * (exponent + 1) / (2 * np.pi) * lobe


def phong_specular(k_s, exponent, lobe):
    """Specular part of the modified Phong BRDF, k_s (n + 2) / (2 pi) cos^n(alpha)."""
    return k_s * ((exponent + 2) / (2 * np.pi) * lobe)


def trace_secondary(prim, realmap, virtual, env, cam_radiance, settings: TraceSettings,
                    bright_luminance: float | None = None):
    """Lines 13-41 for every secondary sample; returns per-lane contributions.
    ``bright_luminance``: where given, the direct estimate's part from table samples of at
    least this luminance (the sun) is also returned (``e_sun_*``)."""
    import drjit as dr
    import mitsuba as mi

    n_primary = dr.width(prim["dist"])
    n_lanes = n_primary * settings.secondary
    lane = dr.arange(mi.UInt32, n_lanes)
    parent = lane // settings.secondary
    glossy_scene = virtual.any_glossy
    keys = ("is_real", "pos", "n", "wo", "dist") + (("glossy", "k_s", "exponent") if glossy_scene else ())
    p = {k: dr.gather(type(prim[k]), prim[k], parent) for k in keys}
    rng = _rng(n_lanes, settings.seed, SEED_SECONDARY)
    is_real, pos, n, wo = p["is_real"], p["pos"], p["n"], p["wo"]
    origin = _offset(pos, n, p["dist"])
    zero = mi.Color3f(0.0)
    n_per_pixel = settings.aa * settings.secondary
    u_env, u1, u2 = interleaved_strata(parent // settings.aa, (lane % settings.secondary) * settings.aa + parent % settings.aa,
                                       n_per_pixel, realmap.width, settings.seed, rng)
    d_env, l_env, pdf_env = env.draw(rng, u_env)  # line 15-16: get_importance_sample, L_env
    lobe_prob = dr.select(p["glossy"], settings.lobe_probability, 0.0) if glossy_scene else None
    wi, pdf_i, cos_i = sample_brdf(wo, n, p.get("exponent"), lobe_prob, u1, u2, rng)  # line 27
    env_secondary = env.draw(rng)  # shades a virtual indirect hit (line 28)
    # Materialise what every ray cast below reads, so that no cast recomputes it.
    dr.eval(p, origin, d_env, l_env, pdf_env, wi, pdf_i, cos_i, env_secondary)

    # --- Direct illumination (lines 14-25)
    cos_env = dr.dot(n, d_env)
    lit = cos_env > 0
    shadow_ray = mi.Ray3f(origin, d_env)
    hit_dist_v = virtual.hit_distance(shadow_ray, lit)  # trace_optix_sray
    hit_r, hit_dist_r, _ = realmap.march(origin, d_env, lit)  # trace_ss_sray
    e_sample = l_env * (dr.maximum(cos_env, 0.0) / pdf_env)
    unoccluded_r = lit & ~hit_r
    unoccluded_rv = unoccluded_r & ~dr.isfinite(hit_dist_v)
    out = {}
    if bright_luminance is not None:  # the same samples' part from the map's bright texels
        bright = dr.dot(l_env, mi.Color3f(*map(float, LUMINANCE))) >= bright_luminance
        out.update(e_sun_r=dr.select(is_real & unoccluded_r & bright, e_sample, zero),
                   e_sun_rv=dr.select(is_real & unoccluded_rv & bright, e_sample, zero),
                   e_sun_v=dr.select(~is_real & unoccluded_rv & bright, e_sample, zero))
    out.update(
        is_real=is_real,
        e_dir_r=dr.select(is_real & unoccluded_r, e_sample, zero),
        e_dir_rv=dr.select(is_real & unoccluded_rv, e_sample, zero),
        e_dir_v=dr.select(~is_real & unoccluded_rv, e_sample, zero),
        dist_dir=dr.select(lit, dr.minimum(hit_dist_v, hit_dist_r), dr.inf),
        dist_dir_r=dr.select(lit, hit_dist_r, dr.inf),
        lambda_dir=occluder_slope(cos_env, dr.minimum(hit_dist_v, hit_dist_r), lit),
        lambda_dir_r=occluder_slope(cos_env, hit_dist_r, lit),
    )

    # --- Indirect illumination (lines 26-40)
    valid = (cos_i > 0) & (pdf_i > 0)
    ray_ind = mi.Ray3f(origin, wi)
    hit_dist_v, l_ind_v = trace_optix_iray(ray_ind, valid, realmap, virtual, env_secondary)
    hit_r, hit_dist_r, hit_pixel = realmap.march(origin, wi, valid)  # trace_ss_iray
    l_ind_r = dr.gather(mi.Color3f, cam_radiance, hit_pixel, hit_r)
    nearest_virtual = dr.isfinite(hit_dist_v) & (hit_dist_v < hit_dist_r)
    # Nearer hit wins; only-virtual / only-real hits and misses are the cases line 37 omits.
    l_ind_rv = dr.select(nearest_virtual, l_ind_v, dr.select(hit_r, l_ind_r, zero))
    weight = dr.select(valid, cos_i / dr.maximum(pdf_i, 1e-20), 0.0)
    out["e_ind_rv"] = dr.select(is_real, l_ind_rv * weight, zero)
    out["e_ind_v"] = dr.select(is_real, zero, l_ind_rv * weight)
    out["e_ind_r"] = dr.select(is_real & hit_r, l_ind_r * weight, zero)
    out["dist_ind"] = dr.select(valid, dr.minimum(hit_dist_v, hit_dist_r), dr.inf)
    out["dist_ind_r"] = dr.select(valid, hit_dist_r, dr.inf)
    out["lambda_ind"] = occluder_slope(cos_i, dr.minimum(hit_dist_v, hit_dist_r), valid)
    out["lambda_ind_r"] = occluder_slope(cos_i, hit_dist_r, valid)
    if glossy_scene:
        from_env, from_scene = glossy_radiance(p, env, d_env, l_env, pdf_env, cos_env, unoccluded_rv, wi, pdf_i,
                                               cos_i, valid, l_ind_rv, ~dr.isfinite(hit_dist_v) & ~hit_r, lobe_prob)
        out["glossy"] = from_env + from_scene
        out["glossy_scene"] = from_scene
        # The same samples with nothing in the way and no bounce light: the filter's control
        # variate, whose environment sampling noise L_glossy shares.
        out["glossy_free"] = glossy_radiance(p, env, d_env, l_env, pdf_env, cos_env, lit, wi, pdf_i, cos_i,
                                             valid, zero, valid, lobe_prob)[0]
    return out


def glossy_radiance(p, env, d_env, l_env, pdf_env, cos_env, unoccluded_env, wi, pdf_i, cos_i, valid, l_ind, escaped,
                    lobe_prob):
    """Phong-lobe radiance of a glossy virtual surface (env units), one sample of each
    strategy. Environment light is reached both by the table sample and by the BRDF sample
    when it escapes, combined by multiple importance sampling (balance heuristic; the
    table's density is the continuous one it was drawn from), so that a sharp lobe no
    longer rests on the few table entries that fall inside it; bounce light (a hit) comes
    from the BRDF sample alone. Returns (the environment's part, the part reflected from
    the scene), mi.Color3f each: the filter takes them apart."""
    import drjit as dr
    import mitsuba as mi

    wo, n, exponent = p["wo"], p["n"], p["exponent"]
    lobe_env, _ = phong_lobe(wo, n, d_env, exponent)
    lobe_i, _ = phong_lobe(wo, n, wi, exponent)
    pdf_brdf_env = brdf_pdf(wo, n, d_env, exponent, lobe_prob)
    l_env_i, pdf_env_i = env.lookup(wi)
    cos_e = dr.maximum(cos_env, 0.0)
    via_table = dr.select(unoccluded_env, lobe_env * cos_e / (pdf_env + pdf_brdf_env), 0.0) * l_env
    lobe_cos_i = lobe_i * dr.select(valid, cos_i, 0.0)
    via_brdf = lobe_cos_i * dr.select(escaped, 1.0 / dr.maximum(pdf_env_i + pdf_i, 1e-20), 0.0) * l_env_i
    scale = phong_specular(p["k_s"], exponent, 1.0)
    zero = mi.Color3f(0.0)  # other surfaces: select, as their lobe terms need not be finite
    return (dr.select(p["glossy"], scale * (via_table + via_brdf), zero),
            dr.select(p["glossy"], scale * (lobe_cos_i / dr.maximum(pdf_i, 1e-20) * l_ind), zero))


def occluder_slope(cos_theta, hit_dist, active):
    """lambda = cos^2(theta) / z of a ray that hit at distance z (1 / m; 0 for no hit): how
    fast the hit's direction sweeps past a point moving along the surface (flatland's
    cos^2(theta_occ) / z, docs/fourier.md)."""
    import drjit as dr

    return dr.select(active & dr.isfinite(hit_dist), cos_theta * cos_theta / dr.maximum(hit_dist, 1e-3), 0.0)


def trace_optix_iray(ray, active, realmap, virtual, env_sample):
    """Virtual indirect hit: distance (+inf if none) and outgoing radiance (env units).

    Only a few per cent of indirect rays hit a virtual object, so their shading runs as a
    compacted wavefront over the hit lanes alone, then is scattered back.
    """
    import drjit as dr
    import mitsuba as mi

    hit_dist = virtual.hit_distance(ray, active)
    lanes = dr.compress(dr.isfinite(hit_dist))
    radiance = dr.zeros(mi.Color3f, dr.width(hit_dist))
    if dr.width(lanes) > 0:
        sub_ray = dr.gather(mi.Ray3f, ray, lanes)
        sub_env = tuple(dr.gather(type(x), x, lanes) for x in env_sample)
        dr.scatter(radiance, shade_virtual_hit(sub_ray, realmap, virtual, sub_env), lanes)
    return hit_dist, radiance


def shade_virtual_hit(ray, realmap, virtual, env_sample):
    """Radiance leaving the virtual hit of ``ray`` towards its origin: diffuse k_d / pi times
    one secondary shadow ray to ``env_sample`` = (direction, L_env, pdf), a table sample,
    tested against virtual and real occluders."""
    import drjit as dr
    import mitsuba as mi

    si = virtual.intersect(ray, mi.Bool(True))
    hit = si.is_valid()
    n = facing(si.sh_frame.n, ray.d)
    k_d, _, _, _ = virtual.material(si, hit)
    d_env, l_env, pdf_env = env_sample
    cos_env = dr.dot(n, d_env)
    lit = hit & (cos_env > 0)
    origin = _offset(si.p, n, si.t)
    blocked_v = dr.isfinite(virtual.hit_distance(mi.Ray3f(origin, d_env), lit))
    blocked_r, _, _ = realmap.march(origin, d_env, lit & ~blocked_v)
    visible = lit & ~blocked_v & ~blocked_r
    return dr.select(visible, k_d * l_env * (cos_env / (np.pi * pdf_env)), mi.Color3f(0.0))


def expected_lobe_radiance(prim, glossy_maps: dict):
    """Per primary sample, what the glossy estimator averages to with nothing in the way and
    no bounce light: k_s n . V(r) (``envmap.GlossyMap.with_cosine``, the map of the
    sample's Phong exponent; 0 for other surfaces): the expectation of the filter's control
    variate (mi.Color3f)."""
    import drjit as dr
    import mitsuba as mi

    n = prim["n"]
    mirror = mi.reflect(prim["wo"], n)
    out = mi.Color3f(0.0)
    for exponent, glossy in glossy_maps.items():
        mine = prim["glossy"] & (prim["exponent"] == exponent)
        out = dr.select(mine, glossy.with_cosine(mirror, n, mine), out)
    return prim["k_s"] * out


def trace(realmap, virtual, env, cam_radiance, settings: TraceSettings, glossy_maps: dict | None = None,
          bright_luminance: float | None = None):
    """Run Algorithm 1 over the whole frame and return the per-pixel buffers, as Dr.Jit
    arrays (``buffers.to_numpy_buffers`` makes host copies). ``glossy_maps``: a
    ``GlossyMap`` per Phong exponent of the scene's glossy materials; ``bright_luminance``:
    the luminance from which a table sample counts as the map's bright part (``E_sun_*``
    buffers; None: no split)."""
    prim = trace_primary(realmap, virtual, settings)
    prim["lobe_expected"] = expected_lobe_radiance(prim, glossy_maps or {})
    lanes = trace_secondary(prim, realmap, virtual, env, cam_radiance, settings, bright_luminance)
    coverage = coverage_samples(realmap, virtual, settings)
    return accumulate(prim, lanes, settings.aa, settings.secondary, coverage)
