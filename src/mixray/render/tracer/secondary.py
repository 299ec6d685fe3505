"""Algorithm 1, lines 13-41: per secondary sample, direct light through a table sample and
one bounce of indirect light through a BRDF sample, each ray traced against both worlds:
the virtual geometry by Mitsuba (Algorithm 1's ``trace_*_optix``: Embree on a CPU, OptiX on
a GPU) and the real geometry by the screen-space march (``trace_ss_*``).

Estimators (E: irradiance in env radiance units x sr; a white furnace of radiance L gives
pi L): direct L_env cos / pdf; indirect L_ind cos / pdf, a real hit's radiance from the
camera image (L_cam / exposure), a virtual hit's by one shadow ray to a table sample;
escaped indirect rays add nothing (the environment is counted in direct). Glossy radiance
reaches the environment by both strategies, combined by MIS.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..camera import face_against
from ..device import evaluate
from ..environment import LUMINANCE
from .primary import PrimaryHits
from .sampling import (
    SEED_SECONDARY,
    brdf_pdf,
    interleaved_strata,
    offset_origin,
    phong_lobe,
    phong_specular,
    rng_stream,
    sample_brdf,
)


@dataclass
class LaneEstimates:
    """Per secondary sample: each buffer's one-sample estimate (0 on lanes of the other
    kind) and the rays' hit distances (m, inf = none) and occluder slopes (1 / m)."""

    is_real: object
    e_dir_r: object
    e_dir_rv: object
    e_dir_v: object
    dist_dir: object
    dist_dir_r: object
    lambda_dir: object
    lambda_dir_r: object
    e_ind_r: object = None
    e_ind_rv: object = None
    e_ind_v: object = None
    dist_ind: object = None
    dist_ind_r: object = None
    lambda_ind: object = None
    lambda_ind_r: object = None
    e_sun_r: object = None  # where the map has a sun: the direct estimates' part from it
    e_sun_rv: object = None
    e_sun_v: object = None
    glossy: object = None  # where the scene has glossy materials
    glossy_scene: object = None
    glossy_free: object = None


@dataclass
class SecondarySamples:
    """Per secondary sample: its primary hit (``PrimaryHits``, the fields it needs), the
    ray origin, the environment table sample (world direction, radiance, pdf per sr, cosine
    with the normal) and the BRDF sample (direction, mixture pdf, cosine)."""

    hit: PrimaryHits
    origin: object
    d_env: object
    l_env: object
    pdf_env: object
    cos_env: object
    wi: object
    pdf_i: object
    cos_i: object
    lobe_prob: object  # per lane, or None in a scene without glossy materials


@dataclass
class HitLight:
    """What shades a virtual indirect hit, per lane: a table sample (world direction,
    radiance in env units, pdf per sr) for its shadow ray (line 28), and the two uniform
    numbers of its own bounce ray (None: the hit's direct light alone)."""

    d_env: object
    l_env: object
    pdf_env: object
    u_bounce: object = None

    def gather(self, lanes) -> HitLight:
        """The lanes ``lanes`` (mi.UInt32) of every field."""
        fields = (self.d_env, self.l_env, self.pdf_env, self.u_bounce)
        return HitLight(*(None if x is None else dr.gather(type(x), x, lanes) for x in fields))


def draw_secondary(prim: PrimaryHits, realmap, env, settings, glossy_scene: bool):
    """The secondary samples of every primary one (lines 15-16 and 27), and what shades a
    virtual indirect hit (``HitLight``: line 28's table sample, and the hit's bounce ray)."""
    n_primary = dr.width(prim.dist)
    n_lanes = n_primary * settings.secondary
    lane = dr.arange(mi.UInt32, n_lanes)
    parent = lane // settings.secondary
    keys = ("is_real", "pos", "n", "wo", "dist", "pixel") + (("glossy", "k_s", "exponent") if glossy_scene else ())
    hit = PrimaryHits(**{k: dr.gather(type(getattr(prim, k)), getattr(prim, k), parent) for k in keys})
    primary_id = hit.pixel * settings.aa + parent % settings.aa  # the parent's id in the frame
    rng = rng_stream(primary_id * settings.secondary + lane % settings.secondary, settings.seed, SEED_SECONDARY)
    origin = offset_origin(hit.pos, hit.n, hit.dist)
    n_per_pixel = settings.aa * settings.secondary
    u_env, u1, u2 = interleaved_strata(
        hit.pixel,
        (lane % settings.secondary) * settings.aa + parent % settings.aa,
        n_per_pixel,
        realmap.width,
        settings.seed,
        rng,
    )
    d_env, l_env, pdf_env = env.draw(rng, u_env)  # get_importance_sample, L_env
    lobe_prob = dr.select(hit.glossy, settings.lobe_probability, 0.0) if glossy_scene else None
    wi, pdf_i, cos_i = sample_brdf(hit.wo, hit.n, hit.exponent, lobe_prob, u1, u2, rng)  # sample_BRDF
    u_bounce = mi.Point2f(rng.next_float32(), rng.next_float32()) if settings.virtual_hit_bounce else None
    hit_light = HitLight(*env.draw(rng), u_bounce)
    # Materialise the sampled directions and radiance, which every kernel below reads, so that
    # none recomputes them; the primary hit's fields are gathered where they are read (a
    # primary sample's secondaries are adjacent lanes: cheaper than writing them out).
    d_env, l_env, pdf_env, wi, pdf_i, cos_i, hit_light = evaluate(d_env, l_env, pdf_env, wi, pdf_i, cos_i, hit_light)
    samples = SecondarySamples(hit, origin, d_env, l_env, pdf_env, dr.dot(hit.n, d_env), wi, pdf_i, cos_i, lobe_prob)
    return samples, hit_light


def trace_secondary(prim: PrimaryHits, scene, settings) -> LaneEstimates:
    """Lines 13-41 for every secondary sample of ``scene`` (``tracer.TraceScene``)."""
    realmap, virtual, real = scene.realmap, scene.virtual, scene.real_world()
    glossy_scene = virtual.any_glossy
    s, hit_light = draw_secondary(prim, realmap, scene.env, settings, glossy_scene)
    is_real = s.hit.is_real
    zero = mi.Color3f(0.0)

    # Both rays of a sample against the virtual geometry, then against the real world, whose
    # marches share one loop (distances t in metres, +inf where nothing is hit).
    lit = s.cos_env > 0
    valid = (s.cos_i > 0) & (s.pdf_i > 0)
    t_dir_v = virtual.hit_distance(mi.Ray3f(s.origin, s.d_env), lit)  # trace_optix_sray
    t_ind_v, l_ind_v = trace_virtual_iray(mi.Ray3f(s.origin, s.wi), valid, real, virtual, hit_light)
    (hit_dir_r, t_dir_r, _), (hit_ind_r, t_ind_r, l_ind_r) = real.trace_rays(
        s.origin,
        [(s.d_env, lit, ~is_real | dr.isfinite(t_dir_v)), (s.wi, valid, ~is_real | dr.isfinite(t_ind_v))],
    )  # trace_ss_sray, trace_ss_iray

    # --- Direct illumination (lines 14-25)
    e_sample = s.l_env * (dr.maximum(s.cos_env, 0.0) / s.pdf_env)
    unoccluded_r = lit & ~hit_dir_r
    unoccluded_rv = unoccluded_r & ~dr.isfinite(t_dir_v)
    out = LaneEstimates(
        is_real=is_real,
        e_dir_r=dr.select(is_real & unoccluded_r, e_sample, zero),
        e_dir_rv=dr.select(is_real & unoccluded_rv, e_sample, zero),
        e_dir_v=dr.select(~is_real & unoccluded_rv, e_sample, zero),
        dist_dir=dr.select(lit, dr.minimum(t_dir_v, t_dir_r), dr.inf),
        dist_dir_r=dr.select(lit, t_dir_r, dr.inf),
        lambda_dir=occluder_slope(s.cos_env, dr.minimum(t_dir_v, t_dir_r), lit),
        lambda_dir_r=occluder_slope(s.cos_env, t_dir_r, lit),
    )
    if scene.sun_luminance is not None:  # the same samples' part from the map's sun
        sun = dr.dot(s.l_env, mi.Color3f(*map(float, LUMINANCE))) >= scene.sun_luminance
        out.e_sun_r = dr.select(is_real & unoccluded_r & sun, e_sample, zero)
        out.e_sun_rv = dr.select(is_real & unoccluded_rv & sun, e_sample, zero)
        out.e_sun_v = dr.select(~is_real & unoccluded_rv & sun, e_sample, zero)

    # --- Indirect illumination (lines 26-40)
    nearest_virtual = dr.isfinite(t_ind_v) & (t_ind_v < t_ind_r)
    # Nearer hit wins; only-virtual / only-real hits and misses are the cases line 37 omits.
    l_ind_rv = dr.select(nearest_virtual, l_ind_v, dr.select(hit_ind_r, l_ind_r, zero))
    weight = dr.select(valid, s.cos_i / dr.maximum(s.pdf_i, 1e-20), 0.0)
    out.e_ind_rv = dr.select(is_real, l_ind_rv * weight, zero)
    out.e_ind_v = dr.select(is_real, zero, l_ind_rv * weight)
    out.e_ind_r = dr.select(is_real & hit_ind_r, l_ind_r * weight, zero)
    out.dist_ind = dr.select(valid, dr.minimum(t_ind_v, t_ind_r), dr.inf)
    out.dist_ind_r = dr.select(valid, t_ind_r, dr.inf)
    out.lambda_ind = occluder_slope(s.cos_i, dr.minimum(t_ind_v, t_ind_r), valid)
    out.lambda_ind_r = occluder_slope(s.cos_i, t_ind_r, valid)
    if glossy_scene:
        escaped = ~dr.isfinite(t_ind_v) & ~hit_ind_r
        from_env, from_scene = glossy_radiance(s, scene.env, unoccluded_rv, valid, l_ind_rv, escaped)
        out.glossy = from_env + from_scene
        out.glossy_scene = from_scene
        # The same samples with nothing in the way and no bounce light: the filter's control
        # variate, whose environment sampling noise L_glossy shares.
        out.glossy_free = glossy_radiance(s, scene.env, lit, valid, zero, valid)[0]
    return out


def glossy_radiance(s: SecondarySamples, env, unoccluded_env, valid, l_ind, escaped):
    """Phong-lobe radiance of a glossy virtual surface (env units), one sample of each
    strategy: environment light through the table sample (where ``unoccluded_env``) and
    through the BRDF sample where it ``escaped``, combined by multiple importance sampling
    (balance heuristic, with the continuous density the table was drawn from); bounce light
    ``l_ind`` through the BRDF sample alone. Returns (the environment's part, the part
    reflected from the scene), mi.Color3f each: the filter takes them apart."""
    hit = s.hit
    wo, n, exponent = hit.wo, hit.n, hit.exponent
    lobe_env, _ = phong_lobe(wo, n, s.d_env, exponent)
    lobe_i, _ = phong_lobe(wo, n, s.wi, exponent)
    pdf_brdf_env = brdf_pdf(wo, n, s.d_env, exponent, s.lobe_prob)
    l_env_i, pdf_env_i = env.lookup(s.wi)
    cos_e = dr.maximum(s.cos_env, 0.0)
    via_table = dr.select(unoccluded_env, lobe_env * cos_e / (s.pdf_env + pdf_brdf_env), 0.0) * s.l_env
    lobe_cos_i = lobe_i * dr.select(valid, s.cos_i, 0.0)
    via_brdf = lobe_cos_i * dr.select(escaped, 1.0 / dr.maximum(pdf_env_i + s.pdf_i, 1e-20), 0.0) * l_env_i
    scale = phong_specular(hit.k_s, exponent, 1.0)
    zero = mi.Color3f(0.0)  # other surfaces: select, as their lobe terms need not be finite
    return (
        dr.select(hit.glossy, scale * (via_table + via_brdf), zero),
        dr.select(hit.glossy, scale * (lobe_cos_i / dr.maximum(s.pdf_i, 1e-20) * l_ind), zero),
    )


def occluder_slope(cos_theta, hit_dist, active):
    """lambda = cos^2(theta) / z of a ray that hit at distance z (1 / m; 0 for no hit): how
    fast the hit's direction sweeps past a point moving along the surface (flatland's
    cos^2(theta_occ) / z, docs/fourier.md)."""
    return dr.select(active & dr.isfinite(hit_dist), cos_theta * cos_theta / dr.maximum(hit_dist, 1e-3), 0.0)


def trace_virtual_iray(ray, active, real, virtual, light: HitLight):
    """trace_optix_iray: the virtual indirect hit's distance (+inf if none) and outgoing
    radiance (env units). Few indirect rays hit a virtual object, so their shading runs as
    a compacted wavefront over the hit lanes alone, then is scattered back."""
    hit_dist = virtual.hit_distance(ray, active)
    lanes = dr.compress(dr.isfinite(hit_dist))
    radiance = dr.zeros(mi.Color3f, dr.width(hit_dist))
    if dr.width(lanes) > 0:
        sub_ray = dr.gather(mi.Ray3f, ray, lanes)
        dr.scatter(radiance, shade_virtual_hit(sub_ray, real, virtual, light.gather(lanes)), lanes)
    return hit_dist, radiance


def shade_virtual_hit(ray, real, virtual, light: HitLight):
    """Radiance leaving the virtual hit of ``ray`` towards its origin (env units), diffuse:
    k_d / pi times one shadow ray to the table sample of ``light``, tested against virtual
    and real (``realgeometry.RealWorld``) occluders, plus, where ``light`` has its numbers,
    the hit's own bounce light from the real world by one cosine-sampled ray (k_d / pi
    L cos / pdf = k_d L: a real hit's radiance, nothing where a virtual surface is nearer or
    the ray escapes, the environment being counted by the shadow ray)."""
    si = virtual.intersect(ray, mi.Bool(True))
    hit = si.is_valid()
    n = face_against(si.sh_frame.n, ray.d)
    k_d, _, _, _ = virtual.material(si, hit)
    d_env, l_env, pdf_env = light.d_env, light.l_env, light.pdf_env
    cos_env = dr.dot(n, d_env)
    lit = hit & (cos_env > 0)
    origin = offset_origin(si.p, n, si.t)
    blocked_v = dr.isfinite(virtual.hit_distance(mi.Ray3f(origin, d_env), lit))
    if light.u_bounce is None:
        blocked_r, _ = real.occlusion(origin, d_env, lit & ~blocked_v)
        bounce = mi.Color3f(0.0)
    else:  # the shadow and bounce rays march in one loop
        d_bounce = mi.Frame3f(n).to_world(mi.warp.square_to_cosine_hemisphere(light.u_bounce))
        t_v = virtual.hit_distance(mi.Ray3f(origin, d_bounce), hit)
        shadow, own_bounce = (d_env, lit & ~blocked_v, None), (d_bounce, hit, None)
        (blocked_r, _, _), (hit_r, t_r, l_real) = real.trace_rays(origin, [shadow, own_bounce])
        bounce = dr.select(hit_r & (t_r < t_v), k_d * l_real, mi.Color3f(0.0))
    visible = lit & ~blocked_v & ~blocked_r
    return dr.select(visible, k_d * l_env * (cos_env / (np.pi * pdf_env)), mi.Color3f(0.0)) + bounce
