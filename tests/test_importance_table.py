"""The supplementary's Sec. 1.1 check: rendering from the precomputed 4096-sample table
against fresh, independent environment samples, on a diffuse sphere under a real HDR map."""

from __future__ import annotations

import os

import numpy as np

from mixray import Renderer
from mixray.capture import Intrinsics
from mixray.envmap import load_environment
from mixray.scene import Scene
from mixray.synthetic import plane_capture
from mixray.tracer import TraceSettings
from mixray.virtual import Material, VirtualObject

HDR = os.path.join(os.path.dirname(__file__), "..", "examples", "desk", "brown_photostudio_06_1k.hdr")


def _sphere_renderer(env_source):
    intr = Intrinsics(40.0, 40.0, 12.0, 12.0)
    capture = plane_capture([0, 0, 50.0], [0, 0, -1], intr, 24, 24)  # far background wall
    ball = VirtualObject({"type": "sphere", "center": [0, 0, 2.0], "radius": 0.5}, Material(albedo=(0.8, 0.8, 0.8)))
    env = load_environment(HDR, rotation=(0, 40, 0))
    return Renderer(Scene(capture, env, [ball], TraceSettings(aa=16, secondary=64)), env_source=env_source)


def test_table_1024spp_matches_fresh_4096spp_within_noise():
    """A 4096-entry table is itself one Monte Carlo estimate: drawing from it adds the
    per-pixel noise of its draws and a fixed error of at most that of a 4096-sample
    i.i.d. estimate. Both bounds are measured here from independent renders."""
    table, fresh = _sphere_renderer("table"), _sphere_renderer("fresh")
    a1, a2 = (table.render(seed=s, filtered=False).buffers for s in (1, 4))  # 1024 spp, table
    b1, b2 = (fresh.render(seed=s, filtered=False, secondary=256).buffers for s in (2, 3))  # 4096, fresh
    inside = (a1["M"] == 0) & (a2["M"] == 0) & (b1["M"] == 0) & (b2["M"] == 0)  # on the sphere
    assert inside.sum() > 200
    ea1, ea2, eb1, eb2 = (x["E_dir_v"][inside] for x in (a1, a2, b1, b2))
    var_table1024 = np.mean((ea1 - ea2) ** 2) / 2
    var_fresh4096 = np.mean((eb1 - eb2) ** 2) / 2
    rms_ab = np.sqrt(np.mean((ea1 - eb1) ** 2))
    # noise of both renders + the table's fixed error (bounded by an i.i.d. 4096 estimate)
    explained = np.sqrt(var_table1024 + 2 * var_fresh4096)
    # RMS over ~600 x 3 values: its relative sampling error is ~2 %; allow 5 of those.
    assert rms_ab < 1.10 * explained, (rms_ab, explained)
    # No bias beyond the table's own error bound (4 sigma of an i.i.d. 4096-sample
    # estimate) plus 4 standard errors of the mean over independent pixels.
    d = (ea1 - eb1).ravel()
    assert abs(d.mean()) < 4 * np.sqrt(var_fresh4096) + 4 * d.std(ddof=1) / np.sqrt(d.size)
    print(f"\nSec. 1.1: mean E {eb1.mean():.4g}; rms(table1024 - fresh4096) = {rms_ab:.4g}, "
          f"explained by noise + table bound {explained:.4g}; mean difference {d.mean():.3g} "
          f"({d.mean() / eb1.mean():.2%})")
