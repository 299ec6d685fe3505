"""The composite stage (render.composite): differential rendering, its guard where the real
irradiance goes to 0, its layers, and the "auto" exposure."""

from __future__ import annotations

import numpy as np
import pytest

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.buffers import Buffers
from mixray.render.camera import Intrinsics
from mixray.render.composite import GUARD_FRACTION, composite, estimate_exposure, irradiance_ratio
from mixray.render.environment import constant_environment
from mixray.render.tracer import TraceSettings

from ..helpers import FLOOR_Y, pitched_pose, table_cosine_terms


def synthetic_buffers(h=6, w=8, seed=0):
    """NumPy Buffers with the composite's inputs: real pixels (M = 1) with E_r ~ 1, a row of
    mixed pixels and a row of virtual ones."""
    rng = np.random.default_rng(seed)

    def rgb(lo, hi):
        return rng.uniform(lo, hi, (h, w, 3)).astype(np.float32)

    m = np.ones((h, w), np.float32)
    m[-2] = 0.5
    m[-1] = 0.0
    return Buffers(
        E_dir_r=rgb(0.8, 1.2),
        E_dir_rv=rgb(0.3, 1.0),
        E_ind_r=rgb(0.0, 0.1),
        E_ind_rv=rgb(0.0, 0.2),
        E_dir_v=rgb(0.5, 2.0),
        E_ind_v=rgb(0.0, 0.3),
        L_glossy=rgb(0.0, 0.2),
        k_V=rgb(0.1, 0.9),
        M=m,
    )


def test_matte_is_the_irradiance_ratio_and_bounded_where_the_real_irradiance_vanishes():
    """Where E_r = E_dir_r + E_ind_r is above the floor (GUARD_FRACTION = 5 % of its mean over
    the real pixels) the matte is the ratio E_rv / E_r; at pixels whose real samples were all
    shadowed (E_r -> 1e-7 and 0) it is 1 + (E_rv - E_r) / floor, so bounded by
    1 + E_rv / floor (~21 here, where the unguarded ratio would be ~1e7 or inf); virtual
    pixels (M = 0) get 1."""
    b = synthetic_buffers()
    b.E_dir_r[0, 0], b.E_ind_r[0, 0] = 1e-7, 0.0
    b.E_dir_r[0, 1], b.E_ind_r[0, 1] = 0.0, 0.0
    e_r, e_rv = b.E_dir_r + b.E_ind_r, b.E_dir_rv + b.E_ind_rv
    floor = GUARD_FRACTION * float(e_r[b.M > 0].mean())
    matte = irradiance_ratio(b)
    assert np.all(np.isfinite(matte))
    above = (e_r >= floor) & (b.M > 0)[..., None]
    assert np.allclose(matte[above], (e_rv / np.maximum(e_r, floor))[above], rtol=1e-5)
    for px in ((0, 0), (0, 1)):
        assert np.allclose(matte[px], 1 + (e_rv[px] - e_r[px]) / floor, rtol=1e-5)
        assert np.all(matte[px] <= 1 + e_rv[px] / floor + 1e-5) and np.all(matte[px] < 25)
    assert np.all(matte[b.M == 0] == 1.0)


def test_composite_is_plate_times_matte_plus_the_virtual_layer():
    """composite = M L_cam matte + (1 - M) exposure (k_V / pi (E_dir_v + E_ind_v) + L_glossy)
    (camera units), and its layers rebuild it: plate x matte x (1 - alpha) + the
    premultiplied virtual colour, alpha = 1 - M."""
    b = synthetic_buffers()
    plate = np.random.default_rng(1).uniform(0.1, 0.9, (6, 8, 3)).astype(np.float32)
    exposure = 1.7
    image, layers = composite(b, plate, exposure)
    m = b.M[..., None]
    virtual = exposure * (b.k_V / np.pi * (b.E_dir_v + b.E_ind_v) + b.L_glossy)
    assert np.allclose(image, m * plate * irradiance_ratio(b) + (1 - m) * virtual, rtol=1e-5)
    alpha = layers.virtual_rgba[..., 3:]
    assert np.allclose(alpha, 1 - m)
    assert np.allclose(plate * layers.matte * (1 - alpha) + layers.virtual_rgba[..., :3], image, rtol=1e-5)


@pytest.mark.parametrize("radiance", [(1.0, 1.0, 1.0), (1.3, 1.0, 0.6)], ids=["white", "warm"])
def test_auto_exposure_recovers_a_known_exposure(radiance):
    """A grey real floor (albedo 0.5, the estimator's assumption) under a constant
    environment L, photographed with exposure k: L_cam = k 0.5 L (it receives pi L, and
    leaves 0.5 / pi of it). "auto" (capture exposure None) recovers k up to the table's own
    error at the floor's normal: est = k pi lum(L) / lum(E_table(n)) exactly (1e-5), and
    E_table within its i.i.d. bound (and 1 %) of pi lum(L). The renderer then uses it."""
    k = 0.37
    intr = Intrinsics(40.0, 40.0, 23.5, 17.5)
    colour = k * 0.5 * np.asarray(radiance)
    capture = plane_capture(
        [0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50), color=tuple(colour), exposure=None
    )
    r = Renderer(Scene(capture, constant_environment(radiance), [], TraceSettings(aa=4, secondary=4)))
    _, x = table_cosine_terms(r.table, [0.0, -1.0, 0.0])  # grey: the map's luminance is its channel mean
    lum = float(np.asarray(radiance) @ np.array([0.2126, 0.7152, 0.0722]))
    e_table = x.mean() * lum / radiance[0]
    assert r.exposure == pytest.approx(k * np.pi * lum / e_table, rel=1e-5)
    assert abs(x.mean() - np.pi * radiance[0]) < min(4 * x.std() / np.sqrt(x.size), 0.01 * np.pi * radiance[0])
    assert r.render(seed=0, filtered=False).exposure == r.exposure
    # estimate_exposure alone, on the same inputs
    assert estimate_exposure(capture.color, r.normal_world(), r.table) == pytest.approx(r.exposure, rel=1e-6)
