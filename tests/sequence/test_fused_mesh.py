"""The fused surface as the real geometry of a sequence (``real_geometry = "mesh"``): its
vertex colours are the frames' mean within their noise, and a ray that meets a part of it
the current frame does not see takes the fused colour."""

from __future__ import annotations

from dataclasses import replace

import drjit as dr
import mitsuba as mi
import numpy as np

from mixray.eval.synthetic import plane_capture
from mixray.render.camera import Intrinsics, backproject
from mixray.render.realgeometry import GeometrySettings, RealGeometry
from mixray.render.realworld import RealWorldMap
from mixray.sequence.fusion import FusedMap

INTR = Intrinsics(60.0, 60.0, 32.0, 24.0)
SIGMA = 0.02  # the frames' colour noise (camera units)


def colour_field(points: np.ndarray) -> np.ndarray:
    """The wall's true colour at world points: linear in x and y (camera units)."""
    return np.stack([0.3 + 0.2 * points[:, 0], 0.4 - 0.1 * points[:, 1], np.full(len(points), 0.25)], -1)


def wall_frame(x_offset_m: float, rng):
    """A 64 x 48 frame of a wall 1.5 m ahead, the camera shifted sideways by ``x_offset_m``,
    coloured by ``colour_field`` plus Gaussian noise."""
    pose = np.eye(4)
    pose[0, 3] = x_offset_m
    capture = plane_capture([0, 0, 1.5], [0, 0, -1], INTR, 64, 48, cam_to_world=pose)
    points = backproject(capture.depth_m, INTR).reshape(-1, 3) + pose[:3, 3]
    colour = colour_field(points).reshape(48, 64, 3) + rng.normal(0, SIGMA, (48, 64, 3))
    return replace(capture, color=colour.astype(np.float32))


def fused_wall():
    rng = np.random.default_rng(0)
    frames = [wall_frame(x, rng) for x in (-0.4, 0.0, 0.4)]
    fused = FusedMap()
    for f in frames:
        fused.integrate(f)
    return fused, frames


def test_fused_vertex_colours_are_the_frames_mean_within_their_noise():
    """Each vertex's colour is a weighted mean of the frames' noisy samples near it (several
    pixels a voxel, up to 3 frames): its error from the true field stays below the noise of
    one sample (RMSE < SIGMA), and its mean (a bias) below an eighth of it. Neighbouring
    vertices share voxels, so their errors are correlated and a 1 / sqrt(V) standard error
    would not bound the mean; measured: RMSE 0.016, mean error < 0.0016 per channel."""
    fused, frames = fused_wall()
    fused.surface(frames[1])
    mesh = fused.arrays
    error = mesh.color - colour_field(mesh.vertices.astype(np.float64))
    assert len(mesh.vertices) > 1000
    assert np.sqrt(np.mean(error**2)) < SIGMA
    assert np.all(np.abs(error.mean(axis=0)) < SIGMA / 8)


def test_a_ray_to_fused_geometry_off_the_frame_takes_the_fused_colour():
    """Rendering the middle frame in mesh mode: rays to the part of the wall only the side
    frames saw (outside the middle frame's view) meet the fused mesh and come back with its
    colour (over the exposure); rays to the part the frame sees take the frame's pixels."""
    fused, frames = fused_wall()
    surface, _ = fused.surface(frames[1])
    realmap = RealWorldMap(frames[1], None, surface)
    exposure = 2.0
    cam_radiance = realmap.radiance_env_units(exposure)
    geometry = RealGeometry(realmap, cam_radiance, GeometrySettings(mode="mesh", extend_planes=False), exposure)
    assert geometry.fused is not None
    # Rays from a point in front of the wall towards wall points left of the frame's view
    # (x < -0.8 m: the view covers |x| < 0.8 m at 1.5 m) and towards its centre.
    origin = np.array([0.0, 0.0, 0.5])
    targets = np.array([[-1.05, 0.1, 1.5], [-0.95, -0.2, 1.5], [0.05, 0.05, 1.5]])
    d = targets - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = mi.Point3f(*(mi.Float(np.full(3, c, np.float32)) for c in origin))
    rays_d = mi.Vector3f(*(mi.Float(d[:, k].astype(np.float32)) for k in range(3)))
    hit, t, radiance = geometry.trace(o, rays_d, mi.Bool(True))
    dr.eval(hit, t, radiance)
    assert np.all(np.array(hit))
    radiance = np.array(radiance).T
    true = colour_field(targets) / exposure
    # Off the frame: the fused colour, within the noise of a few averaged samples.
    assert np.all(np.abs(radiance[:2] - true[:2]) < 3 * SIGMA / exposure)
    # On the frame: the frame's own noisy pixel, within 4 sigma of one sample.
    assert np.all(np.abs(radiance[2] - true[2]) < 4 * SIGMA / exposure)
