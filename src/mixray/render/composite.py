"""Composite stage: differential rendering (Debevec 1998) of the virtual objects into the capture.

Units: ``L_cam`` and all outputs are camera units (linear pixel values); irradiance buffers
are environment units; ``exposure`` converts environment radiance to camera units.

* Real surfaces: L_cam + (k_R / pi)(E_rv - E_r) with the real albedo k_R = pi L_cam / E_r
  estimated from the image, i.e. L_cam * E_rv / E_r. The albedo estimate is guarded:
  k_R = pi L_cam / max(E_r, E_floor), E_floor = GUARD_FRACTION of the mean real irradiance, so the
  matte is 1 + (E_rv - E_r) / max(E_r, E_floor): the ratio wherever the real-only
  irradiance is above the floor, and bounded where it is not (a silhouette pixel's one or
  two real samples, all shadowed, would otherwise divide by ~0).
* Virtual surfaces: exposure * (k_V / pi * E_v + L_glossy).
* Mixed pixels: M * real + (1 - M) * virtual.

The compositor layers: ``virtual_rgba`` is the virtual objects premultiplied by
alpha = 1 - M, ``matte`` the per-channel E_rv / E_r over real pixels (shadows and bounce
light that multiply the plate), so that composite = plate * matte * M + virtual_rgb.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .environment import LUMINANCE

GUARD_FRACTION = 0.05
ASSUMED_REAL_ALBEDO = 0.5
EXPOSURE_CHUNK = 256  # normals a block of estimate_exposure's cosine matrix (4 MB at 4096 table entries)


@dataclass
class Layers:
    """The compositor layers: composite = plate * matte * M + virtual_rgba's colour."""

    virtual_rgba: np.ndarray  # H x W x 4, camera units, premultiplied by alpha = 1 - M
    matte: np.ndarray  # H x W x 3, the guarded E_rv / E_r (1 where no real surface is seen)


def irradiance_ratio(buffers, influence: np.ndarray | None = None) -> np.ndarray:
    """Guarded E_rv / E_r per channel (H x W x 3) of NumPy ``Buffers``; 1 where no real
    surface is seen and outside ``influence`` (H x W bool: culled pixels, ``render.culling``)."""
    e_r = buffers.E_dir_r + buffers.E_ind_r
    e_rv = buffers.E_dir_rv + buffers.E_ind_rv
    real = buffers.M > 0
    if influence is not None:
        real = real & influence
    floor = GUARD_FRACTION * (float(e_r[real].mean()) if real.any() else 1.0) + 1e-12
    ratio = 1.0 + (e_rv - e_r) / np.maximum(e_r, floor)
    return np.where(real[..., None], ratio, 1.0).astype(np.float32)


def composite(buffers, l_cam: np.ndarray, exposure: float, influence=None) -> tuple[np.ndarray, Layers]:
    """(composite H x W x 3 in camera units, its layers) of NumPy ``Buffers`` over the plate
    ``l_cam`` (camera units); ``exposure``: camera units per unit of env radiance;
    ``influence``: where given (H x W bool), the pixels the matte is taken from (elsewhere 1)."""
    m = buffers.M[..., None]
    matte = irradiance_ratio(buffers, influence)
    virtual = exposure * (buffers.k_V / np.pi * (buffers.E_dir_v + buffers.E_ind_v) + buffers.L_glossy)
    virtual_rgb = (1 - m) * virtual
    layers = Layers(np.concatenate([virtual_rgb, 1 - m], axis=-1).astype(np.float32), matte)
    return (m * l_cam * matte + virtual_rgb).astype(np.float32), layers


def estimate_exposure(l_cam: np.ndarray, normal_world: np.ndarray, table, stride: int = 8) -> float:
    """Exposure ("auto"): camera units per unit of environment radiance.

    Assumes the real surfaces are grey on average (albedo 0.5) and unoccluded: the median
    over pixels of lum(L_cam) / (0.5 / pi * lum(E(n))), E(n) the environment irradiance
    for the pixel's normal estimated from the whole 4096-sample table.
    """
    n = normal_world[::stride, ::stride].reshape(-1, 3)
    lum_cam = l_cam[::stride, ::stride].reshape(-1, 3) @ LUMINANCE
    dirs, radiance, pdf = table.to_numpy()
    weight = (radiance @ LUMINANCE) / pdf
    e_n = np.empty(len(n), np.result_type(n, dirs, weight))
    for start in range(0, len(n), EXPOSURE_CHUNK):  # each chunk's cosines stay in the cache
        cosines = n[start : start + EXPOSURE_CHUNK] @ dirs.T
        e_n[start : start + EXPOSURE_CHUNK] = np.maximum(cosines, 0.0, out=cosines) @ weight / table.size
    ok = (e_n > 1e-8 * max(e_n.max(), 1e-30)) & (lum_cam > 0)
    if not ok.any():
        return 1.0
    return float(np.median(lum_cam[ok] / (ASSUMED_REAL_ALBEDO / np.pi * e_n[ok])))
