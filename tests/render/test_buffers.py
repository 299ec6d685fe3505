"""The buffer registry (render.buffers): one list of buffers that the tracer fills and every
stage reads; the object_id buffer."""

from __future__ import annotations

import dataclasses

import numpy as np

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.buffers import REGISTRY, SPECS, Buffers
from mixray.render.camera import Intrinsics
from mixray.render.environment import constant_environment
from mixray.render.filtering.plan import AOV_BUFFERS, BUFFER_BANDS, SUN_BUFFERS, SURFACE_BUFFERS
from mixray.render.materials import Material
from mixray.render.tracer import TraceSettings

from ..helpers import rectangle

W, H = 40, 30
INTR = Intrinsics(40.0, 40.0, 19.5, 14.5)


def test_every_buffers_field_has_one_spec_and_every_spec_is_complete():
    """Buffers' fields are the registry's names, in its order, each once; every spec says
    its units and meaning, has 1 or 3 channels and a NumPy dtype; a filtered one (band set)
    names its band model, an existing slope buffer and a surface kind; the filter's plan
    and the sun parts name only registered buffers."""
    names = [f.name for f in dataclasses.fields(Buffers)]
    assert names == [spec.name for spec in REGISTRY] and len(set(names)) == len(names) == len(SPECS)
    for spec in REGISTRY:
        assert spec.units and spec.meaning, spec.name
        assert spec.channels in (1, 3) and np.dtype(spec.dtype), spec.name
        if spec.band is not None:
            assert spec.band in ("direct", "indirect", "glossy") and spec.kind in ("real", "virtual"), spec.name
            assert spec.slope in SPECS and SPECS[spec.slope].channels == 1, spec.name
    used = {*BUFFER_BANDS, *AOV_BUFFERS, *SURFACE_BUFFERS, *SUN_BUFFERS, *SUN_BUFFERS.values()}
    assert used <= set(SPECS), used - set(SPECS)
    assert SPECS["object_id"].dtype == "uint32" and "coverage" not in SPECS


def _render(environment, objects):
    capture = plane_capture([0, 0, 3.0], [0, 0, -1], INTR, W, H)
    return (
        Renderer(Scene(capture, environment, objects, TraceSettings(aa=4, secondary=2)))
        .render(seed=2, filtered=False)
        .buffers
    )


def _check_filled(buffers: Buffers, optional_present: bool):
    h, w = buffers.M.shape
    for spec in REGISTRY:
        value = getattr(buffers, spec.name)
        if spec.optional and not optional_present:
            assert value is None, spec.name
            continue
        assert value is not None, spec.name
        assert value.shape == ((h, w) if spec.channels == 1 else (h, w, 3)), spec.name
        assert value.dtype == np.dtype(spec.dtype), spec.name
        floats = value.astype(np.float64)
        assert np.all(np.isfinite(floats) | spec.name.startswith("dist_")), spec.name  # dist: inf = no hit


def test_the_tracer_fills_every_buffer_of_the_registry(sunny_floor):
    """A traced frame (a glossy and a diffuse object over a real plane) holds every
    non-optional buffer, of its registry shape (H x W, or H x W x 3) and dtype, finite but
    for the hit distances (inf: no hit), and none of the optional ones (the sun's parts: this
    map has no sun); a frame under a sun (conftest's sunny floor) holds those too. as_dict
    drops only the absent ones. The glossy object's pixels, and only they, reflect a lobe."""
    objects = [
        rectangle([-0.3, 0.0, 1.5], (0.2, 0.2), rotate=(0, 180, 0)),
        rectangle([0.3, 0.0, 1.5], (0.2, 0.2), rotate=(0, 180, 0)),
    ]
    objects[1].parts[0].material = Material(
        type="phong", albedo=(0.2, 0.2, 0.2), exponent=16.0, specular=(0.5, 0.5, 0.5)
    )
    b = _render(constant_environment(), objects)
    _check_filled(b, optional_present=False)
    assert set(b.as_dict()) == {s.name for s in REGISTRY if not s.optional}
    assert np.any(b.L_glossy[b.object_id == 2] > 0) and not np.any(b.L_glossy[b.object_id == 1])
    sunny = sunny_floor[1].buffers
    _check_filled(sunny, optional_present=True)
    assert set(sunny.as_dict()) == set(SPECS)


def test_object_id_is_zero_on_real_pixels_and_names_the_object_elsewhere():
    """object_id is 1 + the index of the virtual object a pixel's primary samples see, 0
    where they all see the real surface: with one quad, 1 exactly on the pixels whose
    samples all see it (M = 0), 0 where M = 1, and 1 at its silhouette too (some sample
    saw it); a second quad beside it gets 2 (the lookup from Mitsuba's shapes to the
    objects' order)."""
    quad = rectangle([0.0, 0.0, 1.5], (0.3, 0.2), rotate=(0, 180, 0))
    b = _render(constant_environment(), [quad])
    assert b.object_id.dtype == np.uint32
    assert np.all(b.object_id[b.M == 1] == 0)
    assert np.all(b.object_id[b.M < 1] == 1)
    assert (b.M == 0).sum() > 100 and ((b.M > 0) & (b.M < 1)).any()
    right = rectangle([0.4, 0.0, 1.5], (0.05, 0.05), rotate=(0, 180, 0))
    b2 = _render(constant_environment(), [quad, right])
    assert set(np.unique(b2.object_id)) == {0, 1, 2}
    u_right = int(round(INTR.fx * 0.4 / 1.5 + INTR.cx))
    assert b2.object_id[int(round(INTR.cy)), u_right] == 2
    assert b2.object_id[int(round(INTR.cy)), int(round(INTR.cx))] == 1


def test_per_pixel_buffers_are_the_means_and_extremes_of_their_lanes():
    """accumulate's scatters from the secondary wavefront equal NumPy's reductions of the
    same lanes read back: each kind's mean over its own lanes (real lanes for E_*_r/rv,
    virtual ones for E_*_v and L_glossy), the share of real lanes, the nearest hit and the
    steepest occluder slope; and they are the same bit for bit when traced again."""
    import drjit as dr
    import mitsuba as mi

    from mixray.render import buffers as buffer_stage
    from mixray.render.tracer import footprint_samples, trace_primary, trace_secondary

    objects = [rectangle([0.0, 0.0, 1.5], (0.3, 0.3), rotate=(0, 180, 0))]
    renderer = Renderer(Scene(plane_capture([0, 0, 3.0], [0, 0, -1], INTR, W, H), constant_environment(), objects))
    settings = renderer.trace_settings(seed=5)
    scene = renderer.trace_scene
    ids = np.arange(W * H, dtype=np.uint32)
    per_pixel = settings.aa * settings.secondary

    def trace_once():
        prim = trace_primary(scene.realmap, scene.virtual, settings, mi.UInt32(ids))
        prim.lobe_expected = mi.Color3f(0.0)
        lanes = trace_secondary(prim, scene, settings)
        dr.eval(lanes)
        footprint = footprint_samples(scene.realmap, scene.virtual, settings, ids)
        return lanes, buffer_stage.accumulate(prim, lanes, settings.aa, settings.secondary, footprint)

    lanes, out = trace_once()
    _, again = trace_once()

    def per_lane(x):  # (pixels, lanes of a pixel[, 3])
        a = np.asarray(x, np.float64)
        return (a.T if a.ndim == 2 else a).reshape(W * H, per_pixel, *a.shape[:-1])

    real = per_lane(lanes.is_real).astype(bool)
    n_real, n_virt = real.sum(1), (~real).sum(1)
    assert 0 < n_virt.sum() < real.size  # both kinds of lane are present
    for name, lane_value, count in (
        ("E_dir_r", lanes.e_dir_r, n_real),
        ("E_ind_rv", lanes.e_ind_rv, n_real),
        ("E_dir_v", lanes.e_dir_v, n_virt),
        ("E_ind_v", lanes.e_ind_v, n_virt),
    ):
        want = per_lane(lane_value).sum(1) / np.maximum(count, 1)[:, None]
        got = np.asarray(getattr(out, name), np.float64)
        np.testing.assert_allclose(got.T if got.ndim == 2 else got, want, rtol=1e-5, atol=1e-7, err_msg=name)
    np.testing.assert_allclose(np.asarray(out.M), n_real / per_pixel, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.dist_dir_min), per_lane(lanes.dist_dir).min(1).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(out.lambda_ind_max), per_lane(lanes.lambda_ind).max(1).astype(np.float32))
    for name in ("E_dir_r", "E_ind_v", "dist_ind_min", "lambda_dir_max"):
        assert np.array_equal(np.asarray(getattr(out, name)), np.asarray(getattr(again, name))), name
