"""Real-world map stage: per pixel the real surface's position, normal and depth, and
screen-space ray tracing against it (Algorithm 1's ``real_world_map`` and ``trace_ss_*``).

From one frame (sequences fuse their frames instead, ``sequence.fusion``): holes (depth 0)
are filled from the nearest measured pixel; the depth is smoothed by a bilateral filter
whose range sigma follows the Kinect's depth noise, so depth steps between objects survive
while sensor noise is averaged; normals come from differences over +-10 pixels of the
back-projected points, oriented towards the camera.

The march (``RealWorldMap.march``) steps a ray geometrically in world space, projects each
point to the nearest pixel and reports a hit where the point lies behind the surface by
less than its thickness plus the step's depth change; the hit distance is refined linearly
between the last point in front and the first behind. Leaving the image or passing behind
the camera is a miss, as in the paper. docs/method/realworld.md gives the reasons and
figures behind the constants.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import dataclass

import cv2
import drjit as dr
import mitsuba as mi
import numpy as np

from .camera import backproject, face_against, rotate, transform_point
from .capture import Capture
from .device import device_copy, device_vectors

BILATERAL_RADIUS_PX = 3
BILATERAL_SIGMA_PX = 2.0
MAX_PIXEL_SLACK_M = 0.25


def depth_noise_sigma(z_m: np.ndarray) -> np.ndarray:
    """Range sigma of the bilateral filter (metres) for z-depth ``z_m`` (metres)."""
    return 0.002 + 0.006 * z_m * z_m


def fill_holes(depth_m: np.ndarray) -> np.ndarray:
    """Replace zero depth by the nearest measured depth (OpenCV's 5 x 5 chamfer estimate of
    the Euclidean distance: exact to a few per cent, ties broken by scan order)."""
    holes = depth_m <= 0
    if not holes.any():
        return depth_m.astype(np.float32)
    if holes.all():
        raise ValueError("the depth map has no measured pixel")
    _, label = cv2.distanceTransformWithLabels(holes.astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    measured = ~holes
    depth_of_label = np.zeros(label.max() + 1, np.float32)
    depth_of_label[label[measured]] = depth_m[measured]  # each measured pixel is its own label
    return depth_of_label[label]


def bilateral_depth(
    depth_m: np.ndarray, radius: int = BILATERAL_RADIUS_PX, sigma_px: float = BILATERAL_SIGMA_PX
) -> np.ndarray:
    """Edge-preserving smoothing of a hole-free depth map (vectorised over window offsets)."""
    # Odd reflection continues a plane across the border exactly (edge padding would add a ledge).
    pad = np.pad(depth_m, radius, mode="reflect", reflect_type="odd")
    h, w = depth_m.shape
    inv_two_var_r = 1.0 / (2.0 * depth_noise_sigma(depth_m) ** 2)
    num = np.zeros_like(depth_m)
    den = np.zeros_like(depth_m)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            nb = pad[radius + dy : radius + dy + h, radius + dx : radius + dx + w]
            wgt = np.exp(-(dx * dx + dy * dy) / (2 * sigma_px**2) - (nb - depth_m) ** 2 * inv_two_var_r)
            num += wgt * nb
            den += wgt
    return (num / den).astype(np.float32)


def depth_gradients(depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, |dz| (metres per pixel) to the neighbours along each image axis (columns,
    rows), the smaller of the two one-sided differences, so that a depth edge (where one
    side jumps) does not count; at the image border, the one neighbour's."""

    def smaller_one_sided(axis):
        step = np.abs(np.diff(depth_m, axis=axis))
        inf = np.full_like(np.take(step, [0], axis=axis), np.inf)
        return np.minimum(np.concatenate([step, inf], axis=axis), np.concatenate([inf, step], axis=axis))

    return smaller_one_sided(1), smaller_one_sided(0)


def pixel_depth_slack(depth_m: np.ndarray, gradients: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """How far (metres) the surface inside a pixel can lie behind the pixel-centre depth:
    half its depth change to the neighbours (``gradients``, by default ``depth_gradients``)
    plus 0.1 % of z."""
    gx, gy = gradients or depth_gradients(depth_m)
    return (np.minimum(0.5 * (gx + gy), MAX_PIXEL_SLACK_M) + 1e-3 * depth_m).astype(np.float32)


NORMAL_BASELINE_PX = 10


def normals_from_points(points: np.ndarray, baseline: int = NORMAL_BASELINE_PX) -> np.ndarray:
    """Unit normals (camera frame) facing the camera.

    Tangents are central differences over +-``baseline`` pixels: the Kinect's depth is
    quantised in disparity, a staircase on slanted surfaces, and differences over one pixel
    (or the flatter of the two one-sided ones) tilt normals towards the camera by several
    degrees. Where one side crosses a depth edge (its depth change more than twice the other
    side's), the other side's one-sided difference is used instead.
    """

    def tangent(axis):
        pad = [(0, 0)] * 3
        pad[axis] = (baseline, baseline)
        padded = np.pad(points, pad, mode="edge")
        n = points.shape[axis]
        fwd = np.take(padded, np.arange(2 * baseline, n + 2 * baseline), axis=axis) - points
        bwd = points - np.take(padded, np.arange(0, n), axis=axis)
        zf, zb = np.abs(fwd[..., 2]), np.abs(bwd[..., 2])
        central = fwd + bwd
        use_central = (zf <= 2 * zb + 1e-4) & (zb <= 2 * zf + 1e-4)
        one_sided = np.where((zf <= zb)[..., None], fwd, bwd)
        t = np.where(use_central[..., None], central, one_sided)
        # Image borders: the padded side is a zero difference; use the inner side.
        zero_f, zero_b = np.all(fwd == 0, axis=-1), np.all(bwd == 0, axis=-1)
        t = np.where(zero_f[..., None], bwd, np.where(zero_b[..., None], fwd, t))
        return t

    n = np.cross(tangent(1), tangent(0))
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return face_against(n, points).astype(np.float32)


@dataclass
class MarchSettings:
    """The screen-space march: steps at distances ``t_start_m * growth^k`` (metres), k <
    ``steps``; a surface is ``thickness_m`` deep; points nearer the camera than ``near_m``
    (z, metres) are off the map."""

    t_start_m: float = 0.03
    growth: float = 1.35
    steps: int = 20
    thickness_m: float = 0.03
    near_m: float = 0.05


@dataclass
class FusedMesh:
    """A sequence's fused surface as triangles: ``vertices`` (V x 3, world metres),
    ``faces`` (F x 3) and each vertex's fused ``color`` (V x 3, linear camera units)."""

    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray


@dataclass
class Surface:
    """The real surface seen through each pixel: hole-free z-depth (H x W, metres) and unit
    normals (H x W x 3, camera frame, facing the camera); for a fused sequence, also the
    whole fused surface (``FusedMesh``), which holds what other frames saw."""

    depth_m: np.ndarray
    normal_cam: np.ndarray
    mesh: FusedMesh | None = None


def single_frame_surface(depth_m: np.ndarray, intr) -> Surface:
    """The single-frame map of one raw depth map (metres): holes filled, smoothed, normals."""
    depth_filled = bilateral_depth(fill_holes(depth_m))
    return Surface(depth_filled, normals_from_points(backproject(depth_filled, intr)))


def bfloat16_bits(x: np.ndarray) -> np.ndarray:
    """The upper 16 bits of float32 ``x`` rounded to nearest even (bfloat16), as uint64."""
    bits = np.ascontiguousarray(x, np.float32).view(np.uint32).astype(np.uint64)
    return ((bits + 0x7FFF + ((bits >> 16) & 1)) >> 16) & 0xFFFF


def pack_march_texels(z_far_m: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """What a march step reads of a pixel, in one 64-bit word (gathers dominate the march's
    cost): z_far (metres, float32) in the low half, the depth gradients along columns and
    rows (metres per pixel, bfloat16: they only widen the hit window) above it."""
    z_bits = np.ascontiguousarray(z_far_m, np.float32).view(np.uint32).astype(np.uint64)
    return (z_bits | bfloat16_bits(gradient[..., 0]) << 32 | bfloat16_bits(gradient[..., 1]) << 48).ravel()


def unpack_march_texel(word):
    """(z_far, gradient along columns, along rows) of ``pack_march_texels`` words (mi.UInt64)."""
    upper = mi.UInt32(word >> 32)
    return (
        dr.reinterpret_array(mi.Float, mi.UInt32(word & 0xFFFFFFFF)),
        dr.reinterpret_array(mi.Float, upper << 16),
        dr.reinterpret_array(mi.Float, upper & 0xFFFF0000),
    )


class RealWorldMap:
    """The real-world map of one frame, on the Dr.Jit device. ``surface`` defaults to the
    single-frame map of the capture's depth (a sequence passes its fused surface)."""

    def __init__(self, capture: Capture, march: MarchSettings | None = None, surface: Surface | None = None):
        self.capture = capture
        self.intr = capture.intrinsics
        self.cam_to_world = capture.cam_to_world
        self.world_to_cam = np.linalg.inv(capture.cam_to_world)
        self.height, self.width = capture.shape
        self.settings = march or MarchSettings()
        surface = surface or single_frame_surface(capture.depth_m, self.intr)
        if surface.depth_m.shape != capture.shape:
            raise ValueError(f"surface is {surface.depth_m.shape}, capture {capture.shape}")
        self.depth_filled_m = surface.depth_m.astype(np.float32)
        self.fused_mesh = surface.mesh
        self.normal_cam = surface.normal_cam.astype(np.float32)
        self.z = device_copy(self.depth_filled_m.ravel(), mi.Float)
        gradients = depth_gradients(self.depth_filled_m)
        z_far = (self.depth_filled_m + pixel_depth_slack(self.depth_filled_m, gradients)).astype(np.float32)
        gradient = np.minimum(np.stack(gradients, -1), MAX_PIXEL_SLACK_M).astype(np.float32)
        self.z_far = device_copy(z_far.ravel(), mi.Float)
        self.march_texels = device_copy(pack_march_texels(z_far, gradient), mi.UInt64)
        n = self.normal_cam.reshape(-1, 3)
        self.normal_world = rotate(self.cam_to_world, device_vectors(n))
        p = backproject(self.depth_filled_m, self.intr).reshape(-1, 3)
        self.position_world = transform_point(self.cam_to_world, device_vectors(p, mi.Point3f))
        dr.eval(self.z, self.z_far, self.march_texels, self.normal_world, self.position_world)

    def radiance_env_units(self, exposure: float):
        """L_cam / exposure per pixel: real (diffuse) surface radiance in environment units."""
        c = self.capture.color.reshape(-1, 3) / np.float32(exposure)
        return device_vectors(c, mi.Color3f)

    @property
    def shape_hw(self) -> tuple[int, int]:
        return self.height, self.width

    def pixel_index(self, u, v, active):
        """Nearest pixel of continuous (u, v) and whether it lies inside the image."""
        col, row = mi.Int32(dr.round(u)), mi.Int32(dr.round(v))
        inside = active & (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        return mi.UInt32(dr.select(inside, row * self.width + col, 0)), inside

    def lookup(self, pixel, dir_cam_z, origin, direction, active):
        """real_world_map: distance along the ray, world position and normal at ``pixel``."""
        n = dr.gather(mi.Vector3f, self.normal_world, pixel, active)
        t_centre = dr.gather(mi.Float, self.z, pixel, active) / dir_cam_z
        # A sub-pixel ray meets the pixel's tangent plane, not the pixel-centre depth: on a
        # slanted surface the latter would put the point up to half a pixel's depth change
        # under the surface, where its secondary rays would hit the surface itself.
        centre = dr.gather(mi.Point3f, self.position_world, pixel, active)
        cos_dn = dr.dot(direction, n)
        t_plane = dr.dot(centre - origin, n) / dr.select(dr.abs(cos_dn) > 1e-3, cos_dn, -1e-3)
        t = dr.clip(t_plane, 0.8 * t_centre, 1.25 * t_centre)
        return t, origin + t * direction, n

    def _march_steps(self, o, directions: list, states: list, max_steps: int) -> list:
        """Advance the march states (i, t, dz_prev, dz, hit, going, uv_prev), one per
        camera-frame direction from the common origin ``o``, until step ``max_steps``: the
        rays march in one loop, so that their texel reads overlap in time.

        A step hits where its point lies behind the surface (``z_far``) by less than the
        surface's thickness plus how far the step can have carried it there: the ray's own
        depth change over the step and the surface's depth change under the step's image
        displacement (``depth_gradients``), so that a step crossing a slanted surface counts."""
        s, intr = self.settings, self.intr
        step_fraction = 1.0 - 1.0 / s.growth  # step length / distance, geometric schedule
        width = len(states[0])

        def moving(state):
            return state[5] & (state[0] < max_steps)

        def step(d, state):
            i, t, dz_prev, dz, hit, going, uv_prev = state
            active = moving(state)
            p = o + t * d
            u, v = intr.project_inv_z(p.x, p.y, dr.rcp(p.z))
            pixel, inside = self.pixel_index(u, v, active & (p.z > s.near_m))
            z_far, g_x, g_y = unpack_march_texel(dr.gather(mi.UInt64, self.march_texels, pixel, inside))
            dz_next = p.z - z_far
            under_step = dr.abs(u - uv_prev.x) * g_x + dr.abs(v - uv_prev.y) * g_y
            hit_next = inside & (dz_next > 0) & (dz_next < s.thickness_m + dr.abs(d.z) * t * step_fraction + under_step)
            stepped = (i + 1, dr.select(hit_next, t, t * s.growth), dz, dz_next, hit_next, inside & ~hit_next)
            return tuple(dr.select(active, a, b) for a, b in zip(stepped + (mi.Point2f(u, v),), state))

        def split(flat):
            return [flat[k * width : (k + 1) * width] for k in range(len(directions))]

        def cond(*flat):
            go = [moving(state) for state in split(flat)]
            return functools.reduce(operator.or_, go)

        def body(*flat):
            return sum((step(d, state) for d, state in zip(directions, split(flat))), ())

        flat = dr.while_loop(sum(states, ()), cond, body)
        return split(flat)

    def march(self, origin_world, dir_world, active):
        """trace_ss_ray: (hit, distance t in metres or +inf, hit pixel index)."""
        return self.march_rays(origin_world, [(dir_world, active)])[0]

    def march_rays(self, origin_world, rays: list) -> list:
        """trace_ss_ray of several rays per lane from one origin, ``rays`` a list of (world
        direction, active): one (hit, distance t in metres or +inf, hit pixel index) each."""
        s = self.settings
        o = transform_point(self.world_to_cam, origin_world)
        directions = [rotate(self.world_to_cam, d) for d, _ in rays]
        uv = mi.Point2f(*self.intr.project(o.x, o.y, o.z))
        states = [
            (mi.UInt32(0), mi.Float(s.t_start_m), mi.Float(0.0), mi.Float(0.0), mi.Bool(False), mi.Bool(active), uv)
            for _, active in rays
        ]
        out = []
        for d, (i, t, dz_prev, dz, hit, _, _) in zip(directions, self._march_steps(o, directions, states, s.steps)):
            # Refine linearly between the last point in front (dz_prev < 0) and the first behind.
            t_prev = t / s.growth
            crossed = hit & (dz_prev < 0) & (i > 1)
            refined = t_prev + (t - t_prev) * (-dz_prev) / dr.maximum(dz - dz_prev, 1e-9)
            t_hit = dr.select(hit, dr.select(crossed, refined, t), dr.inf)
            p_hit = o + t_hit * d
            u, v = self.intr.project(p_hit.x, p_hit.y, p_hit.z)
            pixel, _ = self.pixel_index(u, v, hit)
            out.append((hit, t_hit, pixel))
        return out
