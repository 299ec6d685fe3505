"""Shadowed bounce light: the radiance a virtual surface receives from a real pixel.

The plate shows the real room without the virtual objects, so a real surface in an object's
shadow still sends the object the light it sends the camera without it (the floor under a
sphere lights the sphere's underside as if the sphere cast no shadow). A diffuse real
surface's radiance with the objects is L_cam E_rv / E_r: the plate times the pixel's
irradiance ratio, the composite's own matte. ``Renderer.render`` traces the virtual pixels
again through ``shadowed_scene``, with that radiance at their real hits from the ratio of
the frame's first pass, and takes their bounce light with ``merge_bounce``: the same seeds give the same rays, so only the buffers of the virtual surfaces'
bounce light (``BOUNCE_BUFFERS``) change. Hits off the image (a plane, the fused colour)
keep their radiance.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import drjit as dr
import mitsuba as mi
import numpy as np

from ..device import device_vectors, evaluate
from ..realgeometry import RealWorld

BOUNCE_BUFFERS = ("E_ind_v", "L_glossy", "L_glossy_scene")  # the virtual surfaces' light from real hits
MAX_RATIO = 2.0  # a 16-spp ratio is clipped to [0, this]: an object can at most double a surface's light


def shadowed_scene(scene, ratio: np.ndarray):
    """``scene`` (``tracer.TraceScene``) whose real pixels' radiance is multiplied by
    ``ratio`` (H x W x 3, E_rv / E_r per pixel and channel, clipped to [0, MAX_RATIO])."""
    r = np.clip(ratio, 0.0, MAX_RATIO).astype(np.float32).reshape(-1, 3)
    factor = device_vectors(r, mi.Color3f)
    radiance = scene.cam_radiance * factor
    dr.eval(radiance)
    real = scene.real_world()
    geometry = real.geometry
    if geometry is not None:
        geometry = copy.copy(geometry)  # its depth-mesh hits read the pixels' radiance too
        geometry.cam_radiance = radiance
    return replace(scene, cam_radiance=radiance, real=RealWorld(real.realmap, radiance, geometry))


def merge_bounce(buffers, again, virtual):
    """``buffers`` with ``BOUNCE_BUFFERS`` taken from ``again`` where ``virtual`` (mi.Bool per pixel)."""
    fields = {
        k: dr.select(virtual, getattr(again, k), getattr(buffers, k))
        for k in BOUNCE_BUFFERS
        if getattr(buffers, k) is not None
    }
    return replace(buffers, **evaluate(fields))
