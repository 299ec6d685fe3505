"""Buffers stage: per-pixel reduction of the tracer's lanes (Algorithm 1, line 43).

Normalisation at mixed (silhouette) pixels: every irradiance buffer is the mean over the
samples of the surface kind it describes, so that each is an unbiased estimate for that
kind even where a pixel holds both:

* ``E_dir_r``, ``E_ind_r``: real surface, real-only scene; mean over the real samples.
* ``E_dir_rv``, ``E_ind_rv``: real surface, real + virtual scene; mean over real samples.
* ``E_dir_v``, ``E_ind_v``: virtual surface, real + virtual scene; mean over virtual samples.
* ``L_glossy``: Phong-lobe radiance of glossy virtual surfaces; mean over virtual samples.

The paper's single E_rv buffer (sum over all 16 samples / 16) equals
``M * E_rv + (1 - M) * E_v``. Buffers of a kind a pixel does not hold are 0.

``M`` is the primary samples' real fraction (the kinds the lighting samples hold);
``coverage`` pools them with the tracer's coverage samples (``tracer.coverage_samples``),
and is what the composite uses wherever the filter could fill each kind it needs.
"""

from __future__ import annotations

import numpy as np

BUFFER_DOCS = {
    "E_dir_r": "direct irradiance at real surfaces, real-only scene (env radiance units x sr)",
    "E_dir_rv": "direct irradiance at real surfaces, real + virtual scene",
    "E_ind_r": "one-bounce indirect irradiance at real surfaces, real-only scene",
    "E_ind_rv": "one-bounce indirect irradiance at real surfaces, real + virtual scene",
    "E_dir_v": "direct irradiance at virtual surfaces, real + virtual scene",
    "E_ind_v": "one-bounce indirect irradiance at virtual surfaces, real + virtual scene",
    "E_sun_r": "E_dir_r's part from the map's bright texels (the sun), where the map is split (filter.bright_threshold)",
    "E_sun_rv": "E_dir_rv's part from the map's bright texels",
    "E_sun_v": "E_dir_v's part from the map's bright texels",
    "L_glossy": "Phong-lobe reflected radiance of glossy virtual surfaces (env radiance units)",
    "L_glossy_free": "L_glossy's samples with nothing in the way and no bounce light (environment alone)",
    "L_glossy_scene": "L_glossy's part reflected from surfaces its BRDF samples hit (bounce light)",
    "L_glossy_expected": "L_glossy_free's expectation, k_s n . V(r) per primary sample, mean over virtual samples",
    "M": "fraction of primary samples that see a real surface (1 = real pixel): the kinds the lighting samples hold",
    "coverage": "fraction of all camera samples (primary + coverage samples) that see a real surface: the composite's M where the filter fills the kinds",
    "k_V": "diffuse albedo of the virtual surface (texture), mean over the virtual primary and coverage samples",
    "position": "mean world-space position of the visible surface (metres)",
    "normal": "mean world-space unit normal of the visible surface",
    "position_r": "mean world-space position of the real surface, over the real primary samples (metres; 0 if none)",
    "normal_r": "mean world-space unit normal of the real surface, over the real primary samples",
    "position_v": "mean world-space position of the virtual surface, over the virtual primary samples (metres; 0 if none)",
    "normal_v": "mean world-space unit normal of the virtual surface, over the virtual primary samples",
    "phong_exponent": "Phong exponent of glossy virtual surfaces (0 elsewhere), mean over virtual samples",
    "dist_dir_min": "minimum hit distance of direct (shadow) rays, real + virtual occluders, metres; inf = none",
    "dist_ind_min": "minimum hit distance of indirect rays, real + virtual surfaces, metres; inf = none",
    "dist_dir_r_min": "minimum hit distance of direct rays, real occluders only, metres; inf = none",
    "dist_ind_r_min": "minimum hit distance of indirect rays, real surfaces only, metres; inf = none",
    "lambda_dir_max": "max over direct rays of cos^2(theta) / hit distance, real + virtual occluders (1 / m)",
    "lambda_dir_r_max": "max over direct rays of cos^2(theta) / hit distance, real occluders (1 / m)",
    "lambda_ind_max": "max over indirect rays of cos^2(theta) / hit distance, real + virtual (1 / m)",
    "lambda_ind_r_max": "max over indirect rays of cos^2(theta) / hit distance, real surfaces (1 / m)",
}

IRRADIANCE_BUFFERS = ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv", "E_dir_v", "E_ind_v", "L_glossy")


def to_numpy(x, shape_hw) -> np.ndarray:
    """Dr.Jit per-pixel array (scalar or 3-vector) -> H x W (x 3) float32."""
    import drjit as dr

    if dr.depth_v(x) > 1:
        comps = [np.asarray(x[i], dtype=np.float32) for i in range(3)]
        return np.stack([np.broadcast_to(c, (shape_hw[0] * shape_hw[1],)) for c in comps], -1).reshape(*shape_hw, 3)
    return np.asarray(x, dtype=np.float32).reshape(shape_hw)


def to_numpy_buffers(buffers: dict, shape_hw) -> dict[str, np.ndarray]:
    """Host copies of ``accumulate``'s buffers: H x W (x 3) float32 each."""
    return {k: to_numpy(v, shape_hw) for k, v in buffers.items()}


def accumulate(prim, lanes, aa: int, secondary: int, coverage: dict) -> dict:
    """Reduce per-lane samples to per-pixel buffers (see module docstring): Dr.Jit arrays,
    one lane per pixel in row-major order, left on the device for the filter stage.
    ``coverage``: per pixel sums over further camera rays (``tracer.coverage_samples``),
    pooled with the primary samples' into k_V and ``coverage``."""
    import drjit as dr
    import mitsuba as mi

    per_pixel = aa * secondary
    # One kernel for all lanes: block reductions read materialised arrays, and each would
    # otherwise re-trace the whole secondary wavefront.
    dr.eval(lanes)
    w_real = mi.Float(lanes["is_real"])
    n_real = dr.block_sum(w_real, per_pixel)
    n_virt = per_pixel - n_real

    def mean(x, count):  # x: 0 on the lanes of the other kind (the tracer's selects)
        return dr.block_sum(x, per_pixel) / dr.maximum(count, 1.0)

    no_glossy = dr.zeros(mi.Color3f, dr.width(w_real))
    out = {
        "E_dir_r": mean(lanes["e_dir_r"], n_real),
        "E_dir_rv": mean(lanes["e_dir_rv"], n_real),
        "E_ind_r": mean(lanes["e_ind_r"], n_real),
        "E_ind_rv": mean(lanes["e_ind_rv"], n_real),
        "E_dir_v": mean(lanes["e_dir_v"], n_virt),
        **({"E_sun_r": mean(lanes["e_sun_r"], n_real), "E_sun_rv": mean(lanes["e_sun_rv"], n_real),
            "E_sun_v": mean(lanes["e_sun_v"], n_virt)} if "e_sun_r" in lanes else {}),
        "E_ind_v": mean(lanes["e_ind_v"], n_virt),
        "L_glossy": mean(lanes.get("glossy", no_glossy), n_virt),
        "L_glossy_free": mean(lanes.get("glossy_free", no_glossy), n_virt),
        "L_glossy_scene": mean(lanes.get("glossy_scene", no_glossy), n_virt),
        "M": n_real / per_pixel,
        **{f"{k}_min": dr.block_reduce(dr.ReduceOp.Min, lanes[k], per_pixel)
           for k in ("dist_dir", "dist_ind", "dist_dir_r", "dist_ind_r")},
        **{f"{k}_max": dr.block_reduce(dr.ReduceOp.Max, lanes[k], per_pixel)
           for k in ("lambda_dir", "lambda_ind", "lambda_dir_r", "lambda_ind_r")},
    }
    # Per primary sample quantities.
    pw_real = mi.Float(prim["is_real"])
    pw_virt = 1.0 - pw_real
    ones = pw_real + pw_virt
    n_virt_primary = dr.block_sum(pw_virt, aa)
    n_real_primary = aa - n_virt_primary
    n_virt_more = coverage["virtual"]
    n_real_more = coverage["rays"] - n_virt_more
    # Over the primary and the coverage samples together.
    out["coverage"] = (n_real_primary + n_real_more) / (aa + coverage["rays"])
    out["k_V"] = (dr.block_sum(prim["k_d"] * pw_virt, aa) + coverage["k_d"]) / dr.maximum(n_virt_primary + n_virt_more, 1.0)
    out["phong_exponent"] = dr.block_sum(dr.select(prim["glossy"], prim["exponent"], 0.0) * pw_virt, aa) / dr.maximum(n_virt_primary, 1.0)
    out["L_glossy_expected"] = dr.block_sum(prim["lobe_expected"] * pw_virt, aa) / dr.maximum(n_virt_primary, 1.0)
    out["position"] = dr.block_sum(prim["pos"] * ones, aa) / aa
    normal_sum = dr.block_sum(prim["n"] * ones, aa)
    out["normal"] = normal_sum / dr.maximum(dr.norm(normal_sum), 1e-12)
    # The surface of each kind apart (a silhouette pixel sees both), for the filter; from the
    # coverage samples where no primary sample saw that kind (the filter fills its values).
    for suffix, weight, count, more_count in (("r", pw_real, n_real_primary, n_real_more),
                                              ("v", pw_virt, n_virt_primary, n_virt_more)):
        mine = count > 0
        position = dr.select(mine, dr.block_sum(prim["pos"] * weight, aa), coverage[f"position_{suffix}"])
        out[f"position_{suffix}"] = position / dr.maximum(dr.select(mine, count, more_count), 1.0)
        kind_normal = dr.select(mine, dr.block_sum(prim["n"] * weight, aa), coverage[f"normal_{suffix}"])
        out[f"normal_{suffix}"] = kind_normal / dr.maximum(dr.norm(kind_normal), 1e-12)
    dr.eval(out)
    return out
