"""The same-input peer: Debevec's differential rendering (1998) with Mitsuba ``path`` on
exactly what mixray knows of a single frame: the filled depth map as a mesh (``peers.
peer_scene``), the same environment map and virtual objects, and a real albedo recovered
from the capture as mixray sees it.

* Real albedo: k = pi L_cam / E_r per pixel and channel, clipped to [0, 1]: L_cam the plate
  in environment units (colour / exposure), E_r the real surface's irradiance in the
  real-only scene from a converged mixray render (E_dir_r + E_ind_r of averaged buffers);
  a diffuse surface of albedo k under E_r sends L_cam to the camera. Pixels not wholly
  real (M < 1: covered by a virtual object, where the plate still shows the real surface,
  or on its silhouette, where E_r rests on a few samples) take E_r of the nearest wholly
  real pixel.
* Mitsuba ``path`` traces every bounce (``groundtruth.MAX_DEPTH``), as the truth does.
* Differential composite: a real pixel shows L_cam + (I_with - I_without), the change the
  objects make to the peer's own render of the real-only mesh; a virtual pixel shows
  I_with; a silhouette pixel mixes the two by its real fraction M (the objects' coverage,
  geometry both renderers share). Both renders use the same seed, so their noise where the
  objects change nothing cancels.
* Planes: in hybrid mode with ``extend_planes`` the peer gets mixray's extended planes too,
  where the tracer meets them (``RealGeometry.plane_meshes``: not where the frame sees the
  plane onto or in front of the visible surface, which the peer's camera would otherwise
  see too), two-sided, with the mean recovered albedo of the pixels on the plane.
* Equal quality (``peer_curves``, ``peer_record``), as the paper defines it: each method
  against its own converged answer. The peer's differential composite at 1 .. 64 spp (and
  the same through OIDN with the with-objects render's albedo and normal AOVs) against the
  peer at ``CONVERGED_SPP``; the time it needs to reach mixray's filtered-16 error against
  converged mixray, from the fitted power law (``accuracy.time_to_reach``), over mixray's
  frame time. The converged peer against the truth is its method error.

Images are in environment radiance units (exposure 1), as ``mixray eval`` compares them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from ..render.camera import backproject
from .filter_quality import corrected_rmse, rmse
from .groundtruth import MAX_DEPTH
from .peers import oidn, peer_scene, render_with_aovs

CURVE_SPP = (1, 2, 4, 8, 16, 32, 64)
CONVERGED_SPP = 512


def real_albedo(l_cam_env: np.ndarray, e_r: np.ndarray) -> np.ndarray:
    """k = pi L_cam / E_r, clipped to [0, 1] (H x W x 3; 0 where E_r <= 0): ``l_cam_env`` the
    plate in environment radiance units, ``e_r`` the real-only irradiance (env units x sr)."""
    k = np.pi * l_cam_env / np.where(e_r > 0, e_r, np.inf)
    return np.clip(k, 0.0, 1.0).astype(np.float32)


def differential_composite(l_cam_env: np.ndarray, with_objects, without_objects, real_fraction) -> np.ndarray:
    """Debevec's composite (H x W x 3, env units): M (L_cam + I_with - I_without) + (1 - M) I_with."""
    m = np.asarray(real_fraction, np.float32)[..., None]
    return (m * (l_cam_env + with_objects - without_objects) + (1 - m) * with_objects).astype(np.float32)


def plane_albedos(planes, capture, depth_filled_m: np.ndarray, albedo: np.ndarray, tolerance_m: float = 0.01):
    """The RGB albedo of each ``realgeometry.Plane``: the mean of ``albedo`` (H x W x 3) over
    the pixels whose surface lies within ``tolerance_m`` of the plane (0.5 grey if none)."""
    points = backproject(depth_filled_m, capture.intrinsics) @ capture.cam_to_world[:3, :3].T
    points = points + capture.cam_to_world[:3, 3]
    out = []
    for plane in planes:
        near = np.abs((points - plane.centre) @ plane.normal) < tolerance_m
        out.append(albedo[near].mean(axis=0) if near.any() else np.full(3, 0.5))
    return out


@dataclass
class SameInputPeer:
    """The two Mitsuba scenes of one frame (with and without the virtual objects) and what
    the composite needs: the plate in env units and the real fraction per pixel."""

    with_objects: object
    without_objects: object
    l_cam_env: np.ndarray
    real_fraction: np.ndarray

    @staticmethod
    def real_irradiance(converged) -> np.ndarray:
        """E_dir_r + E_ind_r (H x W x 3) of converged NumPy ``Buffers``, pixels not wholly real
        (M < 1) given their nearest wholly real pixel's."""
        from scipy.ndimage import distance_transform_edt

        e_r = converged.E_dir_r + converged.E_ind_r
        missing = np.asarray(converged.M) < 1
        if not missing.any() or missing.all():
            return e_r
        _, (rows, cols) = distance_transform_edt(missing, return_indices=True)
        return e_r[rows, cols]

    @classmethod
    def of(cls, scene, depth_filled_m: np.ndarray, converged, exposure: float, geometry=None) -> SameInputPeer:
        """From a scene (``io.scene_file.Scene``), its filled depth (H x W, m), mixray's
        converged NumPy ``Buffers`` of it (E_dir_r, E_ind_r, M), the exposure in use and, where
        mixray extends planes, its ``realgeometry.RealGeometry`` (their meshes)."""
        l_cam_env = (scene.capture.color / np.float32(exposure)).astype(np.float32)
        albedo = real_albedo(l_cam_env, cls.real_irradiance(converged))
        planes = geometry.planes if geometry is not None else []
        rgb = plane_albedos(planes, scene.capture, depth_filled_m, albedo)
        quads = [(v, f, c) for (v, f), c in zip(geometry.plane_meshes(), rgb)] if planes else []
        return cls(
            peer_scene(scene, depth_filled_m, albedo=albedo, planes=quads, max_depth=MAX_DEPTH),
            peer_scene(scene, depth_filled_m, albedo=albedo, objects=False, planes=quads, max_depth=MAX_DEPTH),
            l_cam_env,
            np.asarray(converged.M, np.float32),
        )

    def render(self, spp: int, seed: int = 0) -> np.ndarray:
        """The differential composite at ``spp`` samples per pixel (env units)."""
        with_objects = np.array(mi.render(self.with_objects, spp=spp, seed=seed), np.float32)[..., :3]
        return self._composite(with_objects, spp, seed)

    def render_denoised(self, spp: int, seed: int = 0) -> np.ndarray:
        """The differential composite through OIDN, with the with-objects render's albedo and
        normal AOVs (what a user of the peer would run)."""
        with_objects, albedo, normal = render_with_aovs(self.with_objects, spp, seed, MAX_DEPTH)
        return oidn(self._composite(with_objects, spp, seed), albedo, normal)

    def _composite(self, with_objects: np.ndarray, spp: int, seed: int) -> np.ndarray:
        """Debevec's composite of ``with_objects`` and the real-only render at the same seed."""
        without_objects = np.array(mi.render(self.without_objects, spp=spp, seed=seed), np.float32)[..., :3]
        return differential_composite(self.l_cam_env, with_objects, without_objects, self.real_fraction)


def peer_curves(peer: SameInputPeer) -> dict:
    """The peer's converged composite (two independent halves of ``CONVERGED_SPP`` / 2) and
    its error-vs-time curves against it: ``plain`` and ``oidn``, a point ({spp, time_s,
    rmse}) per ``CURVE_SPP``, each timed once after one untimed render of each kind (kernels
    compiled); the RMSE has the converged answer's own noise taken out (from its halves)."""
    halves = [peer.render(CONVERGED_SPP // 2, seed=1000 + k) for k in (0, 1)]
    converged = (halves[0] + halves[1]) / 2
    out = {"converged": converged, "plain": [], "oidn": []}
    for name, fn in (("plain", peer.render), ("oidn", peer.render_denoised)):
        fn(1, seed=0)
        for spp in CURVE_SPP:
            t0 = time.perf_counter()
            image = fn(spp, seed=7)
            seconds = time.perf_counter() - t0
            out[name].append(
                {"spp": spp, "time_s": seconds, "rmse": corrected_rmse(image - converged, halves[0] - halves[1])}
            )
    return out


def peer_record(curves: dict, truth: np.ndarray, target_rmse: float, frame_s: float) -> dict:
    """The same-input fields of an eval record: the converged peer's method error against
    ``truth``, and the speed-ups of a mixray frame (``frame_s``, whose error against converged
    mixray is ``target_rmse``) over the peer and the peer + OIDN at equal quality."""
    from .accuracy import time_to_reach

    t_plain, extrapolated_plain = time_to_reach(curves["plain"], target_rmse)
    t_oidn, extrapolated_oidn = time_to_reach(curves["oidn"], target_rmse)
    return {
        "peer_method_error_rmse": rmse(curves["converged"], truth),
        "speedup_vs_peer": t_plain / frame_s,
        "speedup_vs_peer_oidn": t_oidn / frame_s,
        "speedup_vs_peer_extrapolated": extrapolated_plain,
        "speedup_vs_peer_oidn_extrapolated": extrapolated_oidn,
        "peer_curve": curves["plain"],
        "peer_oidn_curve": curves["oidn"],
        "peer_converged_spp": CONVERGED_SPP,
    }
