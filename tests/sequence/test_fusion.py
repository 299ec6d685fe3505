"""TSDF fusion of a sequence's frames (sequence.fusion)."""

from __future__ import annotations

import numpy as np

from mixray.render.capture import Capture, load_color, load_depth
from mixray.sequence.fusion import FusedMap
from mixray.sequence.loaders import TUM_INTRINSICS, load_tum_sequence

from ..helpers import FR1


def test_fusion_fills_holes_and_smooths_normals_on_the_bundled_frames():
    """TSDF fusion of the five frames, ray-cast at each pose: the map is hole-free (fused
    surface, else the single-frame map), the fused depth agrees with the raw depth where both
    exist (median within one 2 cm voxel), it covers raw holes that other frames saw
    (measured 22-55 % of them; the mesh misses 11-20 % of the image, mostly far floor and
    thin objects, where the single-frame map stays), and its normals are smoother than the
    single-frame map's (window-consistency angle, fusion.normal_noise_deg: measured 0.8-0.9
    against 4.1-4.5 degrees)."""
    frames = load_tum_sequence(FR1)
    captures = [
        Capture(load_color(f.color_path), load_depth(f.depth_path, 5000.0), TUM_INTRINSICS["freiburg1"], f.cam_to_world)
        for f in frames
    ]
    fused = FusedMap()
    for c in captures:
        fused.integrate(c)
    for c in captures:
        surface, stats = fused.surface(c)
        assert stats["final_hole_fraction"] == 0.0 and np.all(surface.depth_m > 0)
        assert np.allclose(np.linalg.norm(surface.normal_cam, axis=-1), 1.0, atol=1e-4)
        assert stats["raw_holes_filled_by_fusion"] > 0.1, stats
        depth, _ = fused.raycast(c)
        both = (depth > 0) & (c.depth_m > 0)
        assert np.median(np.abs(depth[both] - c.depth_m[both])) < fused.settings.voxel_size_m
        assert stats["normal_noise_deg_fused"] < stats["normal_noise_deg_single_frame"], stats
