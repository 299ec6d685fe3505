"""Temporal stage: the tracer's irradiance buffers accumulated across the frames of a
sequence, between the tracer and the filter (as SVGF / A-SVGF, for mixray's buffer kinds).

The real world is static and the virtual objects are placed in world space with known
camera poses, so a pixel's earlier samples are found by reprojection: the surface it sees
(its kind's ``position_*`` depth at the pixel centre, world metres) is projected into the
previous camera and the history read there bilinearly, each of the four taps kept only
where the previous frame saw the same kind of surface (real: it held real samples;
virtual: the same ``object_id``) at the projected depth (relative ``depth_tolerance``) with
a normal within ``normal_angle_deg``.
Pixels with no tap left (disocclusions, the image border) start afresh: the spatial filter
alone.

Per kind (real: E_dir_r, E_dir_rv, E_ind_r, E_ind_rv and their sun parts; virtual: E_dir_v,
E_ind_v, E_sun_v and the albedo k_V, whose texture a frame samples at few primary positions;
glossy: below) one history, one alpha and one rejection: E_r and E_rv share them, so the
matte E_rv / E_r keeps the correlation of its shared samples. The blend is
history' = (1 - alpha) history + alpha current with alpha = max(1 / L, 1 / max_history), L
the history length in frames (a cumulative mean up to max_history frames, then an
exponential one). A temporal-gradient test resets it where the lighting changed (a moved
object's shadow, a light): the difference between the current frame's and the history's
local means (``window_px`` box over the pixels holding both) is compared with the noise of
the current mean (the window's variance over its sample count); beyond ``gradient_reset``
standard deviations the history is dropped, between ``gradient_keep`` and that it is
shortened in proportion. A virtual object whose placement changed since the previous frame
loses its pixels' history outright, and so do the real pixels it changes in this frame or
the last (its shadow and bounce light, ``_object_influence``).

The view-dependent glossy term is a third kind (virtual pixels of glossy materials):
L_glossy, its parts and L_glossy_expected, blended as they are, with a history capped where
the view turns against the lobe. The reflected direction turns with the view direction by
the same angle d_theta per frame, a history held at alpha = 1 / L lags about L frames, and
the lobe expectation changes by about n theta d_theta across a Phong lobe of exponent n, so
the history may lag by ``lobe_lag`` lobe widths: L <= ``lobe_lag`` x theta_lobe / d_theta,
theta_lobe = 1 / sqrt(n + 1) rad (docs/method/temporal.md has the measurements behind it).

Out: the accumulated buffers and, per accumulated buffer, the effective samples per pixel
1 / sum_i (w_i^2 / n_i) (w_i the blend's weight of frame i, n_i that frame's samples of the
kind in the pixel), which the filter narrows with (``filtering.accumulation``).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from .camera import backproject
from .environment import LUMINANCE

KIND_BUFFERS = {
    "real": ("E_dir_r", "E_dir_rv", "E_ind_r", "E_ind_rv", "E_sun_r", "E_sun_rv"),
    "virtual": ("E_dir_v", "E_ind_v", "E_sun_v", "k_V"),
    # L_glossy's parts and its control variate's expectation blend alike: the filter's
    # F(L) - beta (F(L_free) - E[L_free]) stays consistent.
    "glossy": ("L_glossy", "L_glossy_free", "L_glossy_scene", "L_glossy_expected"),
}
# The sums whose local means the gradient test compares, per kind.
GRADIENT_SUMS = {
    "real": (("E_dir_rv", "E_ind_rv"), ("E_dir_r", "E_ind_r")),
    "virtual": (("E_dir_v", "E_ind_v"),),
    "glossy": (("L_glossy",),),
}
_NO_KEY = -1  # a pixel that holds no sample of the kind
_MOVED_KEY = -2  # a virtual pixel of an object that moved: matches nothing


@dataclass
class TemporalSettings:
    max_history: float = 16.0  # frames: alpha >= 1 / max_history
    depth_tolerance: float = 0.02  # relative difference of camera z between a pixel and its reprojection
    normal_angle_deg: float = 25.0
    window_px: int = 5  # the gradient test's box
    gradient_keep: float = 2.0  # standard deviations below which the history is kept whole
    gradient_reset: float = 4.0  # and above which it is dropped
    relative_floor: float = 0.02  # the test's noise floor, relative to the local mean (noise-free buffers)
    lobe_lag: float = 0.05  # a glossy history lags the view by at most this many Phong lobe widths


@dataclass
class View:
    """A frame's camera: ``intrinsics`` (render.camera.Intrinsics) and ``cam_to_world`` (4 x 4)."""

    intrinsics: object
    cam_to_world: np.ndarray


@dataclass
class Geometry:
    """Per pixel of one frame and one kind: the surface's camera z (m) in that frame's
    camera, its unit world normal, its key (0 real, 1 + object index virtual, < 0 none)."""

    z: np.ndarray
    normal: np.ndarray
    key: np.ndarray


def camera_points(points_world: np.ndarray, view: View) -> np.ndarray:
    """World points (... x 3, m) in the camera frame of ``view`` (... x 3, m, float32)."""
    pose = np.asarray(view.cam_to_world, np.float64)
    q = points_world.astype(np.float32) - pose[:3, 3].astype(np.float32)
    # Per component, not a matrix product: BLAS threads contend with the renderer's.
    return np.stack([sum(q[..., i] * np.float32(pose[i, j]) for i in range(3)) for j in range(3)], axis=-1)


def pixel_centre_points(position_world: np.ndarray, view: View) -> tuple[np.ndarray, np.ndarray]:
    """(camera z (m), world points (m)) of the surface through each pixel centre at the
    depth of ``position_world`` (H x W x 3, the pixel's mean sample position, jittered within
    the pixel): reprojecting the centres, a still camera reads its history unresampled."""
    z = camera_points(position_world, view)[..., 2]
    cam = backproject(z, view.intrinsics)
    pose = np.asarray(view.cam_to_world, np.float64)
    world = np.stack([sum(cam[..., j] * np.float32(pose[i, j]) for j in range(3)) for i in range(3)], axis=-1)
    return z, (world + pose[:3, 3].astype(np.float32)).astype(np.float32)


def _object_influence(buffers, reach_px: int = 2) -> np.ndarray:
    """The real pixels some of whose rays met a virtual object (E_rv != E_r: the pair shares
    its rays, so they are equal elsewhere), widened by ``reach_px`` for penumbra pixels whose
    few rays missed it."""
    import cv2

    hit = np.any((buffers.E_dir_rv != buffers.E_dir_r) | (buffers.E_ind_rv != buffers.E_ind_r), axis=-1)
    return cv2.dilate(hit.astype(np.uint8), np.ones((2 * reach_px + 1,) * 2, np.uint8)) > 0


def _weighted_sum(x: np.ndarray, cols: list, weights) -> np.ndarray:
    """sum_k weights[k] x[..., cols[k]] (per component, as camera_points)."""
    return sum(x[..., c] * np.float32(wt) for c, wt in zip(cols, weights))


def _view_turn_rad(points_world: np.ndarray, view: View, prev_view: View) -> np.ndarray:
    """Per point (... x 3, m), the angle (rad) between the directions to it from the two
    views' camera centres: how far a reflection seen there turns between the frames."""
    a = points_world - np.asarray(view.cam_to_world, np.float32)[:3, 3]
    b = points_world - np.asarray(prev_view.cam_to_world, np.float32)[:3, 3]
    cos = np.sum(a * b, axis=-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def warp(prev: Geometry, prev_view: View, images: np.ndarray, points_world: np.ndarray, cur: Geometry, settings):
    """The previous frame's ``images`` (H x W x C) read at each current pixel's reprojection:
    (H x W x C warped, H x W bool valid). ``points_world``: the current pixels' surface (m);
    a bilinear tap counts where the previous pixel's key equals the current one, its camera
    z is within ``settings.depth_tolerance`` of the projected z and its normal within
    ``settings.normal_angle_deg``; valid where any tap counts (its weights renormalised).
    Only pixels with a key (>= 0) are reprojected."""
    h, w = prev.z.shape
    out = np.zeros((h * w, images.shape[-1]), np.float32)
    valid = np.zeros(h * w, bool)
    act = np.flatnonzero(cur.key.ravel() >= 0)
    p = camera_points(points_world.reshape(-1, 3)[act], prev_view)
    z = p[:, 2]
    zs = np.where(z > 1e-6, z, 1.0)
    u, v = prev_view.intrinsics.project(p[:, 0], p[:, 1], zs)
    u0, v0 = np.floor(u), np.floor(v)
    fu, fv = (u - u0).astype(np.float32), (v - v0).astype(np.float32)
    u0, v0 = u0.astype(np.int64), v0.astype(np.int64)
    # One gather a tap of the previous surface: camera z, key, normal side by side.
    prev_surface = np.concatenate([prev.z[..., None], prev.key[..., None], prev.normal], axis=-1, dtype=np.float32)
    prev_surface = prev_surface.reshape(-1, 5)
    key = cur.key.ravel()[act].astype(np.float32)
    normal = cur.normal.reshape(-1, 3)[act]
    cos_min = np.float32(math.cos(math.radians(settings.normal_angle_deg)))
    tolerance = (settings.depth_tolerance * zs).astype(np.float32)
    front = z > 1e-6
    index, taps = [], []
    for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):
        uu, vv = u0 + du, v0 + dv
        inside = front & (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
        i = np.where(inside, vv * w + uu, 0)
        s = prev_surface[i]
        ok = (
            inside
            & (s[:, 1] == key)
            & (np.abs(s[:, 0] - z) <= tolerance)
            & (s[:, 2] * normal[:, 0] + s[:, 3] * normal[:, 1] + s[:, 4] * normal[:, 2] >= cos_min)
        )
        index.append(i)
        taps.append(np.where(ok, (fu if du else 1 - fu) * (fv if dv else 1 - fv), np.float32(0)))
    total = taps[0] + taps[1] + taps[2] + taps[3]
    good = total > 1e-3
    flat = images.reshape(h * w, -1)
    inv_total = 1.0 / total[good]
    warped = sum((t[good] * inv_total)[:, None] * flat[i[good]] for i, t in zip(index, taps))
    out[act[good]] = warped
    valid[act[good]] = True
    return out.reshape(images.shape), valid.reshape(h, w)


def _box_means(channels: list, mask: np.ndarray, size: int) -> tuple[list, np.ndarray]:
    """(per H x W channel its mean over the ``mask`` pixels of each size x size box, their count)."""
    import cv2

    m = mask.astype(np.float32)
    stack = np.stack([m, *(c * m for c in channels)], axis=-1).astype(np.float32)
    boxed = cv2.blur(stack, (size, size))
    frac = np.maximum(boxed[..., 0], 1e-6)
    return [boxed[..., i + 1] / frac for i in range(len(channels))], frac * size * size


@dataclass
class _KindHistory:
    geometry: Geometry
    values: np.ndarray  # H x W x 3k, the kind's accumulated buffers side by side
    length: np.ndarray  # H x W, history length in frames
    q: np.ndarray  # H x W, sum_i w_i^2 / n_i: 1 / effective samples per pixel
    influence: np.ndarray  # H x W bool, the pixels the virtual objects changed (``_object_influence``)


@dataclass
class _KindFrame:
    """One kind's share of a frame, as the blend takes it: its buffers ``names`` side by
    side in ``current`` (H x W x 3k), its ``samples`` per pixel (0: none of the kind),
    ``geometries`` (its surface, the same keyed as the previous frame's objects stood, its
    world points in m), the pixels the objects change (``influence``) and the most frames of
    history a pixel may hold (``cap``, None: ``max_history``)."""

    names: list
    current: np.ndarray
    samples: np.ndarray
    geometries: tuple
    influence: np.ndarray
    cap: np.ndarray | None = None


class TemporalAccumulator:
    """The temporal stage's state across the frames of one sequence: feed it each frame's
    tracer buffers in order (``__call__``); ``reset`` starts afresh (a cut)."""

    def __init__(self, settings: TemporalSettings | None = None):
        self.settings = settings or TemporalSettings()
        self.reset()

    def reset(self) -> None:
        self.view: View | None = None
        self.kinds: dict[str, _KindHistory] = {}
        self.placements: list[np.ndarray] = []

    def __call__(self, buffers, view: View, spp_frame: int, placements=()) -> tuple[object, dict[str, np.ndarray]]:
        """(the NumPy ``buffers`` with each kind's irradiance buffers accumulated, {buffer:
        H x W effective samples per pixel}); ``spp_frame``: the frame's samples per pixel,
        ``placements``: the virtual objects' 4 x 4 world-from-object matrices this frame."""
        placements = [np.asarray(p, np.float64) for p in placements]
        moved = [
            i + 1
            for i, p in enumerate(placements)
            if i >= len(self.placements) or not np.allclose(p, self.placements[i], atol=1e-9)
        ]
        # The virtual and glossy kinds share their surface's pixel-centre points.
        centres = {suffix: pixel_centre_points(getattr(buffers, f"position_{suffix}"), view) for suffix in "rv"}

        def kind_state(kind: str):
            frame = self._kind_frame(buffers, view, kind, spp_frame, moved, centres)
            return kind, frame, None if frame is None else self._blend(kind, frame, bool(moved))

        # The kinds are independent NumPy / OpenCV work, which releases the GIL: two threads.
        with ThreadPoolExecutor(2) as pool:
            results = list(pool.map(kind_state, KIND_BUFFERS))
        out, spp = {}, {}
        for kind, frame, state in results:
            if frame is None:
                continue
            self.kinds[kind] = state
            # One array per kind: its buffers share a kernel in the filter where they shared one before.
            holds = frame.samples > 0
            kind_spp = np.where(holds, 1.0 / np.maximum(state.q, 1e-12), float(spp_frame)).astype(np.float32)
            for j, k in enumerate(frame.names):
                out[k] = state.values[..., 3 * j : 3 * j + 3]
                spp[k] = kind_spp
        self.view, self.placements = view, placements
        return replace(buffers, **out), spp

    def _kind_frame(self, buffers, view: View, kind: str, spp_frame: int, moved: list, centres) -> _KindFrame | None:
        """The kind's share of this frame (None: the frame holds none of it); ``centres``:
        suffix ("r" / "v") -> ``pixel_centre_points`` of that surface."""
        m = buffers.M
        names = [k for k in KIND_BUFFERS[kind] if getattr(buffers, k) is not None]
        if kind == "glossy":
            if len(names) < len(KIND_BUFFERS["glossy"]) or buffers.phong_exponent is None:
                return None
            holds = (m < 1) & (buffers.phong_exponent > 0)
            if not holds.any():
                return None
        else:
            holds = m > 0 if kind == "real" else m < 1
        samples = np.where(holds, (m if kind == "real" else 1 - m) * spp_frame, 0.0).astype(np.float32)
        current = np.concatenate([getattr(buffers, k) for k in names], axis=-1).astype(np.float32)
        influence = _object_influence(buffers) if kind == "real" else np.zeros(holds.shape, bool)
        geometries = self._geometry(buffers, kind, holds, moved, centres)
        cap = None
        if kind == "glossy" and self.view is not None:
            cap = np.full(holds.shape, self.settings.max_history, np.float32)
            turn = _view_turn_rad(geometries[2][holds], view, self.view)
            lobe = 1.0 / np.sqrt(np.maximum(buffers.phong_exponent[holds], 0.0) + 1.0)
            cap[holds] = np.clip(self.settings.lobe_lag * lobe / np.maximum(turn, 1e-9), 1.0, self.settings.max_history)
        return _KindFrame(names, current, samples, geometries, influence, cap)

    def _geometry(self, buffers, kind: str, holds: np.ndarray, moved: list, centres: dict):
        """(Geometry in this frame's view, the same with the pixels of the objects ``moved``
        (their ids) keyed to match nothing, world points) of the kind's surface."""
        suffix = "r" if kind == "real" else "v"  # the glossy kind is on the virtual surfaces
        ids = np.zeros(holds.shape, np.int32) if kind == "real" else buffers.object_id.astype(np.int32)
        key = np.where(holds, ids, _NO_KEY).astype(np.int32)
        z, points = centres[suffix]
        geometry = Geometry(z, getattr(buffers, f"normal_{suffix}").astype(np.float32), key)
        lookup = replace(geometry, key=np.where(np.isin(ids, moved) & holds, _MOVED_KEY, key).astype(np.int32))
        return geometry, lookup, points

    def _blend(self, kind: str, frame: _KindFrame, moved: bool) -> _KindHistory:
        """The kind's history after this ``frame``; ``moved``: whether an object moved (then
        the pixels it changed in either frame start afresh: its shadow and bounce light)."""
        (geometry, lookup, points), current, samples = frame.geometries, frame.current, frame.samples
        influence = frame.influence
        s = self.settings
        holds = samples > 0
        prev = self.kinds.get(kind)
        h, w = samples.shape
        if prev is None or prev.values.shape != current.shape:
            hist, valid = np.zeros_like(current), np.zeros((h, w), bool)
            length, q = np.zeros((h, w), np.float32), np.zeros((h, w), np.float32)
        else:
            extra = [prev.length, prev.q, prev.influence.astype(np.float32)]
            stacked = np.concatenate([prev.values, *(x[..., None] for x in extra)], axis=-1)
            warped, valid = warp(prev.geometry, self.view, stacked, points, lookup, s)
            hist, length, q = warped[..., :-3], warped[..., -3], warped[..., -2]
            valid &= holds & (length > 0)
            if moved:
                valid &= ~(influence | (warped[..., -1] > 0))
        drop = self._gradient(kind, frame.names, current, hist, valid, length)
        length = np.where(valid, 1.0 + (1.0 - drop) * length, 1.0)
        if frame.cap is not None:
            length = np.minimum(length, frame.cap)
        alpha = np.maximum(1.0 / length, 1.0 / s.max_history)
        values = hist + alpha[..., None] * (current - hist)
        q = np.square(1 - alpha) * q + np.square(alpha) / np.maximum(samples, 1e-6)
        length = np.minimum(np.where(holds, length, 0.0), s.max_history)
        values = np.where(holds[..., None], values, current)
        return _KindHistory(
            geometry, values.astype(np.float32), length.astype(np.float32), q.astype(np.float32), influence
        )

    def _gradient(self, kind, names, current, hist, valid, length) -> np.ndarray:
        """Per pixel, the share of the history the gradient test drops (0 keep .. 1 reset)."""
        s = self.settings
        drop = np.zeros(valid.shape, np.float32)
        if not valid.any():
            return drop
        for parts in GRADIENT_SUMS[kind]:
            if any(p not in names for p in parts):
                continue
            cols = [3 * names.index(p) + c for p in parts for c in range(3)]
            weights = np.tile(LUMINANCE, len(parts))
            cur, old = _weighted_sum(current, cols, weights), _weighted_sum(hist, cols, weights)
            (cur_mean, cur_sq, hist_mean), count = _box_means([cur, cur * cur, old], valid, s.window_px)
            cur_var = np.maximum(cur_sq - cur_mean * cur_mean, 0.0)
            noise = np.sqrt(cur_var / np.maximum(count, 1.0) * (1.0 + 1.0 / np.maximum(length, 1.0)))
            z = np.abs(cur_mean - hist_mean) / (noise + s.relative_floor * np.abs(hist_mean) + 1e-12)
            drop = np.maximum(drop, np.clip((z - s.gradient_keep) / (s.gradient_reset - s.gradient_keep), 0.0, 1.0))
        return np.where(valid, drop, 1.0)
