"""Buffers stage: the registry of per-pixel buffers and the reduction of the tracer's lanes
into them (Algorithm 1, line 43).

Every irradiance buffer is the mean over the samples of the surface kind it describes, so
each is an unbiased estimate for that kind even at a silhouette pixel that holds both: the
``*_r`` / ``*_rv`` buffers over the pixel's real samples, the ``*_v`` buffers and L_glossy
over its virtual ones; a buffer of a kind the pixel does not hold is 0. The paper's single
E_rv buffer (the sum over all 16 samples / 16) equals M E_rv + (1 - M) E_v.

``REGISTRY`` is the one list of buffers: their type, units, meaning and, for the filtered
ones, the band model, occluder-slope buffer and surface kind the filter gives them. The
tracer, filter, composite, outputs and eval all read it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .device import evaluate


@dataclass(frozen=True)
class BufferSpec:
    """One per-pixel buffer. ``band``: the filter's band model ("direct", "indirect",
    "glossy"; None: not filtered), ``slope``: the buffer of occluder slopes its band reads,
    ``kind``: the surface kind it is filtered over ("real", "virtual"); ``optional``: only
    some scenes have it (a sun, glossy materials)."""

    name: str
    units: str
    meaning: str
    channels: int = 3
    dtype: str = "float32"
    band: str | None = None
    slope: str | None = None
    kind: str | None = None
    optional: bool = False


_E = "env radiance units x sr (irradiance)"
_L = "env radiance units (radiance)"
REGISTRY = (
    BufferSpec(
        "E_dir_r",
        _E,
        "direct irradiance at real surfaces, real-only scene",
        band="direct",
        slope="lambda_dir_max",
        kind="real",
    ),
    BufferSpec(
        "E_dir_rv",
        _E,
        "direct irradiance at real surfaces, real + virtual scene",
        band="direct",
        slope="lambda_dir_max",
        kind="real",
    ),
    BufferSpec(
        "E_ind_r",
        _E,
        "one-bounce indirect irradiance at real surfaces, real-only scene",
        band="indirect",
        slope="lambda_ind_max",
        kind="real",
    ),
    BufferSpec(
        "E_ind_rv",
        _E,
        "one-bounce indirect irradiance at real surfaces, real + virtual scene",
        band="indirect",
        slope="lambda_ind_max",
        kind="real",
    ),
    BufferSpec(
        "E_dir_v",
        _E,
        "direct irradiance at virtual surfaces, real + virtual scene",
        band="direct",
        slope="lambda_dir_max",
        kind="virtual",
    ),
    BufferSpec(
        "E_ind_v",
        _E,
        "one-bounce indirect irradiance at virtual surfaces, real + virtual scene",
        band="indirect",
        slope="lambda_ind_max",
        kind="virtual",
    ),
    BufferSpec("E_sun_r", _E, "E_dir_r's part from the map's sun (spectrum.detect_sun)", optional=True),
    BufferSpec("E_sun_rv", _E, "E_dir_rv's part from the map's sun", optional=True),
    BufferSpec("E_sun_v", _E, "E_dir_v's part from the map's sun", optional=True),
    BufferSpec(
        "L_glossy",
        _L,
        "Phong-lobe reflected radiance of glossy virtual surfaces",
        band="glossy",
        slope="dist_dir_min",
        kind="virtual",
    ),
    BufferSpec(
        "L_glossy_free",
        _L,
        "L_glossy's samples with nothing in the way and no bounce light "
        "(environment alone): the filter's control variate for it",
        band="glossy",
        slope="dist_dir_min",
        kind="virtual",
    ),
    BufferSpec(
        "L_glossy_scene",
        _L,
        "L_glossy's part reflected from the surfaces its BRDF samples hit",
        band="glossy",
        slope="dist_dir_min",
        kind="virtual",
    ),
    BufferSpec(
        "L_glossy_expected",
        _L,
        "L_glossy_free's expectation, k_s n . V(r) per primary sample, mean over the virtual ones",
    ),
    BufferSpec(
        "M",
        "fraction",
        "fraction of primary samples that see a real surface (1 = real pixel): the kinds the lighting samples hold",
        channels=1,
    ),
    BufferSpec(
        "real_fraction",
        "fraction",
        "fraction of all camera samples (primary and footprint samples) "
        "that see a real surface: the composite's M where the filter fills each kind",
        channels=1,
    ),
    BufferSpec(
        "object_id",
        "index",
        "1 + index of the virtual object the pixel's primary samples see (the "
        "highest where they see several); 0 where all see the real surface",
        channels=1,
        dtype="uint32",
    ),
    BufferSpec(
        "k_V", "reflectance", "diffuse albedo of the virtual surface, mean over its primary and footprint samples"
    ),
    BufferSpec("position", "metres, world", "mean position of the visible surface"),
    BufferSpec("normal", "unit, world", "mean normal of the visible surface"),
    BufferSpec(
        "position_r",
        "metres, world",
        "mean position of the real surface over the real primary samples (else the footprint samples'; 0 if none)",
    ),
    BufferSpec("normal_r", "unit, world", "mean normal of the real surface, as position_r"),
    BufferSpec(
        "position_v",
        "metres, world",
        "mean position of the virtual surface over the virtual "
        "primary samples (else the footprint samples'; 0 if none)",
    ),
    BufferSpec("normal_v", "unit, world", "mean normal of the virtual surface, as position_v"),
    BufferSpec(
        "phong_exponent",
        "exponent",
        "Phong exponent of glossy virtual surfaces (0 elsewhere), mean over the virtual samples",
        channels=1,
    ),
    # Per ray kind (direct: shadow rays to the table sample; indirect: BRDF rays) and per
    # occluder set, the nearest hit and the largest occluder slope over the pixel's rays.
    *(
        BufferSpec(f"dist_{ray}{suffix}_min", "metres", f"minimum hit distance of {what} rays, {hits}; inf = none", 1)
        for ray, what in (("dir", "direct"), ("ind", "indirect"))
        for suffix, hits in (("", "real + virtual surfaces"), ("_r", "real surfaces"))
    ),
    *(
        BufferSpec(
            f"lambda_{ray}{suffix}_max", "1 / m", f"max over {what} rays of cos^2(theta) / hit distance, {hits}", 1
        )
        for ray, what in (("dir", "direct"), ("ind", "indirect"))
        for suffix, hits in (("", "real + virtual surfaces"), ("_r", "real surfaces"))
    ),
)
SPECS = {spec.name: spec for spec in REGISTRY}
# The buffers the composite reads for its irradiance (filtered or not).
IRRADIANCE_BUFFERS = ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv", "E_dir_v", "E_ind_v", "L_glossy")

Buffers = dataclasses.make_dataclass(
    "Buffers",
    [(spec.name, object, dataclasses.field(default=None)) for spec in REGISTRY],
    namespace={
        "__doc__": "Per-pixel buffers named as in REGISTRY (Dr.Jit arrays, one lane per pixel in "
        "row-major order, or H x W (x 3) NumPy copies); None where a scene has none.",
        "as_dict": lambda self: {k: v for k, v in vars(self).items() if v is not None},
    },
)


def untraced(name: str) -> float | int:
    """The value an untraced pixel's buffer holds (culled, or outside a tile): a real pixel
    with no samples: M and real_fraction 1, no occluder (distances +inf), all else 0."""
    if name in ("M", "real_fraction"):
        return 1.0
    if SPECS[name].dtype == "uint32":
        return 0
    return float("inf") if name.startswith("dist_") else 0.0


def scatter_to_frame(buffers, pixels, n_pixels: int, into=None):
    """Whole-frame Buffers (``n_pixels`` lanes) from those of the traced ``pixels``
    (mi.UInt32, one lane each): written into the frame buffers ``into`` (another tile's),
    or into new ones whose other pixels hold their ``untraced`` value."""
    out = {}
    for name, value in buffers.as_dict().items():
        frame = getattr(into, name) if into is not None else dr.full(type(value), untraced(name), n_pixels)
        dr.scatter(frame, value, pixels)
        out[name] = frame
    frame_buffers = Buffers(**out)
    dr.eval(frame_buffers)
    return frame_buffers


def to_numpy(x, shape_hw, dtype=np.float32) -> np.ndarray:
    """Dr.Jit per-pixel array (scalar or 3-vector) -> H x W (x 3) NumPy array."""
    if dr.depth_v(x) > 1:
        comps = [np.asarray(x[i], dtype=dtype) for i in range(3)]
        return np.stack([np.broadcast_to(c, (shape_hw[0] * shape_hw[1],)) for c in comps], -1).reshape(*shape_hw, 3)
    return np.asarray(x, dtype=dtype).reshape(shape_hw)


def to_numpy_buffers(buffers, shape_hw):
    """Host copies of ``accumulate``'s buffers, each of its registry dtype."""
    return Buffers(**{k: to_numpy(v, shape_hw, SPECS[k].dtype) for k, v in buffers.as_dict().items()})


def accumulate(prim, lanes, aa: int, secondary: int, footprint) -> Buffers:
    """Reduce the tracer's per-lane samples to per-pixel buffers, left on the device for the
    filter stage. ``prim``: ``tracer.PrimaryHits`` (aa lanes a pixel), ``lanes``:
    ``tracer.LaneEstimates`` (aa x secondary lanes a pixel), ``footprint``:
    ``tracer.FootprintSums``, pooled with the primary samples into k_V, real_fraction and
    each kind's surface."""
    per_pixel = aa * secondary
    # Every per-pixel reduction is a scatter from the secondary wavefront's own kernel, each
    # vector's lanes combined in registers first (a pixel's lanes are adjacent): no per-lane
    # array is written to memory.
    pixel = dr.arange(mi.UInt32, dr.width(lanes.is_real)) // per_pixel

    def reduce(op, value, identity):
        target = dr.full(type(value), identity, dr.width(value) // per_pixel)
        dr.scatter_reduce(op, target, value, pixel, mode=dr.ReduceMode.Local)
        return target

    irradiance = ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv", "E_sun_r", "E_sun_rv", "E_dir_v", "E_ind_v", "E_sun_v")
    estimates = {"n_real": mi.Float(lanes.is_real), **{k: getattr(lanes, k.lower()) for k in irradiance}}
    estimates |= {"L_glossy": lanes.glossy, "L_glossy_free": lanes.glossy_free, "L_glossy_scene": lanes.glossy_scene}
    sums = {k: reduce(dr.ReduceOp.Add, v, 0.0) for k, v in estimates.items() if v is not None}
    extremes = {
        **{
            f"{k}_min": reduce(dr.ReduceOp.Min, getattr(lanes, k), dr.inf)
            for k in ("dist_dir", "dist_ind", "dist_dir_r", "dist_ind_r")
        },
        **{
            f"{k}_max": reduce(dr.ReduceOp.Max, getattr(lanes, k), -dr.inf)
            for k in ("lambda_dir", "lambda_ind", "lambda_dir_r", "lambda_ind_r")
        },
    }
    dr.eval(sums, extremes)  # one kernel: reading a scatter's target would launch it alone
    n_real = sums.pop("n_real")
    n_virt = per_pixel - n_real
    # Each kind's mean over its own lanes: real lanes for *_r and *_rv, virtual ones otherwise.
    out = {k: v / dr.maximum(n_real if k.endswith(("_r", "_rv")) else n_virt, 1.0) for k, v in sums.items()}
    no_glossy = dr.zeros(mi.Color3f, dr.width(n_real))  # a scene without glossy materials
    out |= {k: out.get(k, no_glossy) for k in ("L_glossy", "L_glossy_free", "L_glossy_scene")}
    out |= {k: out.get(k) for k in ("E_sun_r", "E_sun_rv", "E_sun_v")}  # None: no sun split
    out.update(extremes, M=n_real / per_pixel)
    # Per primary sample quantities.
    pw_real = mi.Float(prim.is_real)
    pw_virt = 1.0 - pw_real
    ones = pw_real + pw_virt
    n_virt_primary = dr.block_sum(pw_virt, aa)
    n_real_primary = aa - n_virt_primary
    n_virt_more = footprint.virtual
    n_real_more = footprint.rays - n_virt_more
    out["real_fraction"] = (n_real_primary + n_real_more) / (aa + footprint.rays)
    out["object_id"] = dr.block_reduce(dr.ReduceOp.Max, prim.object_id, aa)
    out["k_V"] = (dr.block_sum(prim.k_d * pw_virt, aa) + footprint.k_d) / dr.maximum(n_virt_primary + n_virt_more, 1.0)
    out["phong_exponent"] = dr.block_sum(dr.select(prim.glossy, prim.exponent, 0.0) * pw_virt, aa) / dr.maximum(
        n_virt_primary, 1.0
    )
    out["L_glossy_expected"] = dr.block_sum(prim.lobe_expected * pw_virt, aa) / dr.maximum(n_virt_primary, 1.0)
    out["position"] = dr.block_sum(prim.pos * ones, aa) / aa
    normal_sum = dr.block_sum(prim.n * ones, aa)
    out["normal"] = normal_sum / dr.maximum(dr.norm(normal_sum), 1e-12)
    # Each kind's surface apart (a silhouette pixel sees both), for the filter; from the
    # footprint samples where no primary sample saw that kind (the filter fills its values).
    for suffix, weight, count, more_count in (
        ("r", pw_real, n_real_primary, n_real_more),
        ("v", pw_virt, n_virt_primary, n_virt_more),
    ):
        mine = count > 0
        position = dr.select(mine, dr.block_sum(prim.pos * weight, aa), getattr(footprint, f"position_{suffix}"))
        out[f"position_{suffix}"] = position / dr.maximum(dr.select(mine, count, more_count), 1.0)
        kind_normal = dr.select(mine, dr.block_sum(prim.n * weight, aa), getattr(footprint, f"normal_{suffix}"))
        out[f"normal_{suffix}"] = kind_normal / dr.maximum(dr.norm(kind_normal), 1e-12)
    return evaluate(Buffers(**out))
