"""The bandwidth + filter stage (render.filtering.stage): invariants with reasons."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.environment import constant_environment
from mixray.render.filtering import grid as grid_module
from mixray.render.filtering import passes as passes_module
from mixray.render.filtering.plan import AOV_BUFFERS, BUFFER_BANDS, SUN_BUFFERS
from mixray.render.fourier import brho_phong
from mixray.render.tracer import TraceSettings

# Shared-exponent neighbours: a grey value comes back within 2^-9 relative (half a step of
# its largest channel), plus fp32 sums.
SHARED_EXPONENT_RTOL = 2.0**-9 + 1e-6


def run_filter(r, buffers):
    """The renderer's filter as if its scene had a Phong material (n = 32): the test scenes
    have none, and the stage skips the glossy buffers of scenes without one."""
    glossy = copy.copy(r.filter)
    glossy.lobe_bands = {32.0: brho_phong(32.0)}
    return glossy(buffers)


def split_kinds(buffers, virtual, real_fraction=None):
    """The plane's buffers with the pixels ``virtual`` (H x W bool) made virtual: M and the
    real fraction 0 there, both kinds' surfaces the plane's (only the kind differs)."""
    m = np.where(virtual, 0.0, 1.0).astype(np.float32)
    return replace(
        buffers,
        M=m,
        real_fraction=m.copy() if real_fraction is None else real_fraction,
        position_r=buffers.position,
        normal_r=buffers.normal,
        position_v=buffers.position,
        normal_v=buffers.normal,
    )


def kind_values(virtual, outside: float):
    """Per filtered buffer, its value inside its kind's pixels (real 1, virtual 5;
    L_glossy_free 0, so that L_glossy's control variate leaves it as it is) and ``outside``
    elsewhere, as H x W x 3 arrays."""
    want = {
        k: 1.0 if kind == "real" else 0.0 if k == "L_glossy_free" else 5.0 for k, (_, _, kind) in BUFFER_BANDS.items()
    }
    arrays = {}
    for k, (_, _, kind) in BUFFER_BANDS.items():
        inside = ~virtual if kind == "real" else virtual
        arrays[k] = np.repeat(np.where(inside, want[k], outside).astype(np.float32)[..., None], 3, axis=2)
    return want, arrays


def test_constant_buffer_is_unchanged(plane_frame):
    """A constant 0.37 in every filtered buffer comes back as 0.37 in the real plane's
    buffers (a normalised filter), within the shared-exponent step; the AOVs are a band and
    a sigma per handed-on buffer."""
    r, f = plane_frame
    b = replace(f.buffers, **{k: np.full_like(getattr(f.buffers, k), 0.37) for k in BUFFER_BANDS})
    out, aovs = run_filter(r, b)
    for k in ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv"):
        assert np.allclose(out[k], 0.37, rtol=SHARED_EXPONENT_RTOL, atol=0), k
    assert set(aovs) == {f"band_{k}" for k in AOV_BUFFERS} | {f"sigma_px_{k}" for k in AOV_BUFFERS}


def test_smooth_region_mean_is_kept_and_noise_falls(plane_frame):
    """On the flat unoccluded plane: the mean is kept within 1 % (borders see one-sided
    kernels); the band is 0, so the widest filter (the radius clamp) applies and the noise
    of 16 samples falls by more than the 4x that 16x the samples would give."""
    r, f = plane_frame
    out, aovs = run_filter(r, f.buffers)
    e_in, e_out = f.buffers.E_dir_r[..., 1], out["E_dir_r"][..., 1]
    assert abs(e_out.mean() / e_in.mean() - 1) < 0.01
    assert np.all(aovs["band_E_dir_r"] == 0)
    assert e_out.std() < e_in.std() / 4


def test_nothing_leaks_across_the_real_virtual_boundary(plane_frame):
    """Half the plane made virtual (same surface, same normals: only the kind differs), each
    buffer 1 (real) or 5 (virtual) inside its kind and 100 outside: every filtered value
    inside its kind is still 1 or 5 (shared-exponent step), where one leaking 100 would
    add far more."""
    r, f = plane_frame
    h, w = f.buffers.M.shape
    virtual = np.zeros((h, w), bool)
    virtual[:, w // 2 :] = True
    want, arrays = kind_values(virtual, outside=100.0)
    out, _ = run_filter(r, replace(split_kinds(f.buffers, virtual), **arrays))
    for k in AOV_BUFFERS:
        inside = ~virtual if BUFFER_BANDS[k][2] == "real" else virtual
        assert np.allclose(out[k][inside], want[k], rtol=SHARED_EXPONENT_RTOL, atol=0), k


@pytest.mark.parametrize("with_sun", [False, True])
def test_a_kind_only_the_footprint_samples_saw_is_filled_from_its_neighbours(plane_frame, with_sun):
    """Either side of a real / virtual edge, a column whose primary samples all saw one kind
    while its footprint samples saw both (real_fraction 0.75 / 0.25): the other kind's values
    come from its neighbours (with a sun, its unfiltered part too), and the composite's M is
    the pooled real fraction."""
    r, f = plane_frame
    h, w = f.buffers.M.shape
    virtual = np.zeros((h, w), bool)
    virtual[:, w // 2 :] = True
    real_fraction = np.where(virtual, 0.0, 1.0).astype(np.float32)
    real_fraction[:, w // 2 - 1] = 0.75
    real_fraction[:, w // 2] = 0.25
    want, arrays = kind_values(virtual, outside=0.0)
    b = replace(split_kinds(f.buffers, virtual, real_fraction), **arrays)
    if with_sun:  # 40 % of each direct buffer from the sun
        b = replace(b, **{part: 0.4 * getattr(b, k) for k, part in SUN_BUFFERS.items()})
    out, _ = run_filter(r, b)
    for k in AOV_BUFFERS:
        column = w // 2 if BUFFER_BANDS[k][2] == "real" else w // 2 - 1  # the kind it lacked
        assert np.allclose(out[k][:, column], want[k], rtol=SHARED_EXPONENT_RTOL, atol=0), k
    assert np.array_equal(out["M"], b.real_fraction)


def test_the_filter_reads_the_tracers_buffers_where_they_are(plane_frame):
    """``render`` hands the filter the tracer's Dr.Jit buffers; NumPy copies of the same
    buffers give the same result, to the bit (the stage converts them first)."""
    r, f = plane_frame
    device = r.trace(r.trace_settings(seed=1))
    on_device, aovs_device = run_filter(r, device)
    from_host, aovs_host = run_filter(r, f.buffers)
    for k in AOV_BUFFERS:
        assert np.array_equal(on_device[k], from_host[k]), k
    assert all(np.array_equal(aovs_device[k], aovs_host[k]) for k in aovs_host)


@pytest.fixture(scope="module")
def odd_frame():
    """A 62 x 45 real plane (sides not multiples of the passes' blocks) with a virtual
    region of 20 x 15 pixels (the sparse kind) and noisy values in every buffer."""
    intr = Intrinsics(60.0, 60.0, 31.0, 22.5)
    capture = plane_capture([0, 0, 2.0], [0, 0, -1], intr, 62, 45)
    r = Renderer(Scene(capture, constant_environment(), [], TraceSettings(aa=4, secondary=4)))
    b = r.render(seed=3, filtered=False).buffers
    virtual = np.zeros(b.M.shape, bool)
    virtual[10:30, 35:50] = True
    rng = np.random.default_rng(7)
    noisy = {k: rng.uniform(0.5, 1.5, getattr(b, k).shape).astype(np.float32) for k in BUFFER_BANDS}
    return r, replace(split_kinds(b, virtual), **noisy)


@pytest.mark.parametrize(
    "module, setting, value",
    [(passes_module, "PASS_BLOCK", 1), (grid_module, "DENSE_ABOVE", 0.0), (grid_module, "DENSE_ABOVE", 1.0)],
)
def test_how_the_passes_are_laid_out_does_not_change_the_result(odd_frame, monkeypatch, capfd, module, setting, value):
    """The passes filter PASS_BLOCK pixels a lane (read by filtering.passes); a kind on a
    small part of the image is filtered on a window around it and over the blocks holding its
    centres only (DENSE_ABOVE, read by filtering.grid: 0 turns both off, 1 makes every kind
    use them). Each pixel's weights and sums are the same, in the same order, either way, so
    the result must not move (1e-6: fp32). Run in Dr.Jit's debug mode, which reports any
    gather or scatter out of its array's bounds."""
    import drjit as dr

    r, b = odd_frame
    dr.set_flag(dr.JitFlag.Debug, True)
    try:
        default, _ = run_filter(r, b)
        monkeypatch.setattr(module, setting, value)
        changed, _ = run_filter(r, b)
    finally:
        dr.set_flag(dr.JitFlag.Debug, False)
    assert "out-of-bounds" not in capfd.readouterr().err
    for k in AOV_BUFFERS:
        assert np.allclose(default[k], changed[k], rtol=1e-6, atol=0), k


def test_the_filter_leaves_the_sun_as_it_is_and_filters_the_rest(sunny_floor):
    """Each direct buffer set to its sun part plus a constant 0.37: the filter returns the
    sun part unchanged (it is left unfiltered) plus the constant (filtered: within the
    shared-exponent step of 0.37, and 1e-4 of the sun's largest value for fp32 sums)."""
    r, f = sunny_floor
    b = replace(f.buffers, **{whole: getattr(f.buffers, sun) + 0.37 for whole, sun in SUN_BUFFERS.items()})
    out, _ = r.filter(b)
    for whole, sun in SUN_BUFFERS.items():
        if whole.endswith("_v"):
            continue  # no virtual surface here
        part = getattr(b, sun)
        assert np.allclose(out[whole] - part, 0.37, rtol=0, atol=0.37 * 2.0**-9 + 1e-4 * part.max()), whole
