"""The probe protocol of ``mixray eval``: ground truth the way users capture light.

A user photographs the environment where the object will stand (a 360-degree camera or a
mirror ball at the insertion point; Debevec 1998), so the map already shows the room around
it. ``probe_map`` makes that map for a ground-truth scene: Mitsuba ``path`` (every bounce)
of the real-only scene traced from the virtual objects' centre (the centre of their
bounding spheres) in every direction, texel by texel of an equirectangular image in
mixray's lat-long convention (``environment.latlong_to_direction``, env frame = world
frame), jittered within each texel. Mitsuba 3.9 has no equirectangular sensor, so the rays
are made here and given to the integrator's ``sample``. The map is cached per scene as
``probe.exr`` (``python examples/groundtruth/build.py --probe``); mixray and the same-input
peer take it as their environment, while the truth stays the full path-traced scene and the
full-knowledge peer keeps the distant map (it models the room as geometry: the probe would
count it twice).
"""

from __future__ import annotations

import os

import drjit as dr
import mitsuba as mi
import numpy as np

from ..io.images import read_exr, write_exr
from ..render.environment import latlong_to_direction, make_environment
from ..render.virtual import VirtualScene
from . import groundtruth

PROBE_FILE = "probe.exr"
PROBE_SIZE = (512, 256)  # width, height: a 0.7-degree texel
PROBE_SPP = 1024
SAMPLES_PER_PASS = 64


def probe_centre(objects) -> np.ndarray:
    """The insertion point (world metres): the mean of the objects' bounding-sphere centres."""
    centres, _, _ = VirtualScene(objects).bounding_spheres()
    return centres.mean(axis=0)


def probe_map(gt, environment, centre, size=PROBE_SIZE, spp: int = PROBE_SPP, seed: int = 0) -> np.ndarray:
    """H x W x 3 radiance (env units) seen from ``centre`` (world metres) in the real-only
    ground-truth scene ``gt`` under ``environment``: ``spp`` jittered rays a texel, traced by
    Mitsuba ``path`` in passes of ``SAMPLES_PER_PASS``."""
    width, height = size
    scene = groundtruth.mitsuba_scene(gt, environment, ())
    integrator = scene.integrator()
    sampler = mi.load_dict({"type": "independent"})
    per_pass = min(spp, SAMPLES_PER_PASS)
    passes = max(1, spp // per_pass)
    lanes = width * height * per_pass
    total = np.zeros((height * width, 3), np.float64)
    origin = mi.Point3f(*(float(x) for x in centre))
    for p in range(passes):
        sampler.seed(seed * 10_000 + p, lanes)
        texel = dr.arange(mi.UInt32, lanes) // per_pass
        u = (mi.Float(texel % width) + sampler.next_1d()) / width
        v = (mi.Float(texel // width) + sampler.next_1d()) / height
        ray = mi.Ray3f(origin, mi.Vector3f(*latlong_to_direction(u, v)))
        radiance, _, _ = integrator.sample(scene, sampler, ray)
        per_texel = dr.block_sum(radiance, per_pass) / per_pass
        dr.eval(per_texel)
        total += np.stack([np.array(per_texel[c], np.float64) for c in range(3)], axis=-1)
    return (total / passes).astype(np.float32).reshape(height, width, 3)


def build_probe(name: str, folder: str, scene, spp: int = PROBE_SPP) -> str:
    """Write ``folder``/probe.exr for ground-truth scene ``name`` (its mixray ``scene``
    gives the distant map and the objects); returns the path."""
    radiance = probe_map(groundtruth.SCENES[name], scene.environment, probe_centre(scene.objects), spp=spp)
    path = os.path.join(folder, PROBE_FILE)
    write_exr(path, {"": radiance})  # float32: a sun or a lamp exceeds half precision
    return path


def probe_environment(folder: str):
    """The cached probe of a ground-truth scene folder as an ``Environment`` (env frame =
    world frame)."""
    path = os.path.join(folder, PROBE_FILE)
    channels = read_exr(path)
    radiance = np.stack([channels[c] for c in "RGB"], axis=-1)
    return make_environment(radiance, np.eye(3), 1.0, path)
