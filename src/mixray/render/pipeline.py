"""The renderer's data flow, stage by stage: capture -> real-world map -> two-mode tracer ->
buffers -> bandwidth + filter -> composite. ``Renderer`` keeps the per-scene set-up (map,
environment table, virtual scene, filter) so that repeated frames (benchmarks, seeds) do
not redo it."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .. import backend
from ..timing import stage_timer
from . import tracer
from .buffers import SPECS, Buffers, to_numpy, to_numpy_buffers
from .composite import Layers, composite, estimate_exposure, irradiance_ratio
from .culling import ConeRadiance, CullInputs, CullRegion, cull_region, full_region, real_irradiance_lower
from .environment import EnvSampler
from .filtering import (
    FILL_RADIUS_PX,
    AxisAlignedFilter,
    FilterSettings,
    IrradianceMap,
    filtered_direct_light,
    glossy_map,
)
from .realgeometry import RealGeometry, RealWorld
from .realworld import RealWorldMap, Surface
from .spectrum import detect_sun, environment_power, power_band
from .temporal import TemporalAccumulator, View
from .tracer import Tiling, TraceScene, TraceSettings, bounce
from .virtual import VirtualScene


@dataclass
class Frame:
    composite: np.ndarray  # H x W x 3 float32, linear camera units
    buffers: Buffers  # the tracer's, unfiltered (NumPy)
    filtered: Buffers  # the same after the filter stage (NumPy)
    layers: Layers  # virtual_rgba (premultiplied), matte
    filter_aovs: dict[str, np.ndarray]  # band_<buffer> (rad / m), sigma_px_<buffer>
    exposure: float
    timings_s: dict[str, float] = field(default_factory=dict)
    culled: np.ndarray | None = None  # H x W bool: pixels left to the plate by influence culling
    settings: dict = field(default_factory=dict)


class Renderer:
    """The per-scene set-up, kept across frames, seeds and edits: what depends only on the
    environment (sampler, table, bands, glossy maps), on the objects (the virtual scene) or
    on the capture (real-world map, exposure, real geometry) is built once and rebuilt
    only when that input changes (``set_capture``, ``set_environment``, the object edits)."""

    def __init__(self, scene, env_source: str = "table", surface: Surface | None = None):
        """``scene``: an ``io.scene_file.Scene``; ``env_source``: "table" (the precomputed
        importance table) or "fresh" (independent samples of the continuous density, the
        paper's baseline); ``surface``: the real surface of the frame (a sequence's fused
        map), by default the single-frame map of ``scene.capture``."""
        backend.ensure_variant()
        self.scene = scene
        self.env_source = env_source
        self.setup_timings: dict[str, float] = {}
        self._region = None  # (what it depends on, CullRegion)
        self._irradiance_lower = None  # (what it depends on, H x W x 3 lower bound of E_r)
        self.tiling: Tiling | None = None  # how frames are traced in tiles (``tracer.Tiling``; None: as memory needs)
        with stage_timer(self.setup_timings, "real_world_map"):
            self.realmap = RealWorldMap(scene.capture, scene.march, surface)
        self._build_environment(self.setup_timings)
        with stage_timer(self.setup_timings, "virtual_scene"):
            self.virtual = VirtualScene(scene.objects)
        self._build_capture_stages(scene.capture.exposure, self.setup_timings)

    def _build_environment(self, timings: dict) -> None:
        """Sampler, table, bands and glossy maps of ``scene.environment``."""
        scene = self.scene
        with stage_timer(timings, "environment_table"):
            self.sampler = EnvSampler(scene.environment)
            # A sun gets its own strata of the table and its own buffers (E_sun_*), left
            # unfiltered; not with fresh samples, whose count of sun samples per pixel varies.
            self.sun_luminance = detect_sun(scene.environment.radiance) if self.env_source == "table" else None
            self.table = self.sampler.table(
                seed=scene.trace.seed, sun_luminance=self.sun_luminance, strata=scene.trace.aa * scene.trace.secondary
            )
            self.env = self.table if self.env_source == "table" else self.sampler
        self._cones = None  # built by the first culled frame
        with stage_timer(timings, "environment_band"):
            radiance = scene.environment.radiance
            power = environment_power(radiance)
            self.env_band = power_band(power)
            self.direct_light = filtered_direct_light(radiance, power, self.table, self.sun_luminance)
            self.glossy_maps: dict = {}
            self._add_glossy_maps(timings)

    def _add_glossy_maps(self, timings: dict) -> None:
        """Per Phong exponent of the scene not mapped yet: the lobe's unoccluded expectation
        from its first moment (the filter's demodulator for L_glossy)."""
        exponents = {m.exponent for o in self.scene.objects for m in o.materials if m.glossy}
        for n in sorted(exponents - set(self.glossy_maps)):
            with stage_timer(timings, "glossy_map"):
                self.glossy_maps[n] = glossy_map(self.scene.environment, n)

    def _build_capture_stages(self, exposure: float | None, timings: dict) -> None:
        """Filter, exposure (estimated where None), real radiance and real geometry of the
        current real-world map, and the tracer's view of it all."""
        scene = self.scene
        self._build_filter()
        with stage_timer(timings, "exposure"):
            self.exposure = exposure
            if self.exposure is None:
                self.exposure = estimate_exposure(scene.capture.color, self.normal_world(), self.table)
            self.cam_radiance = self.realmap.radiance_env_units(self.exposure)
        with stage_timer(timings, "real_geometry"):
            geometry = scene.geometry
            self.real_geometry = None
            if geometry.mode != "screen" or geometry.extend_planes:
                self.real_geometry = RealGeometry(self.realmap, self.cam_radiance, geometry, self.exposure)
            self.real_world = RealWorld(self.realmap, self.cam_radiance, self.real_geometry)
        self._build_trace_scene()

    def cull_region(self) -> CullRegion:
        """The pixels the objects can change (``render.culling``), traced with the filter's
        reach around them; every pixel when there is no object. Kept until the capture, the
        environment, the exposure or an object changes. The first region of a capture
        traces one whole frame for the lower bound of its real-only irradiance."""
        if self._cones is None:
            with stage_timer(self.setup_timings, "cone_table"):
                self._cones = (ConeRadiance(self.scene.environment), IrradianceMap(self.table).max)
        key = (id(self.realmap), id(self._cones), id(self.virtual), self.virtual.version, self.exposure)
        if self._region is None or self._region[0] != key:
            self._region = (key, self._compute_cull_region())
        return self._region[1]

    def _compute_cull_region(self) -> CullRegion:
        shape = self.realmap.shape_hw
        if self.virtual.empty:
            return full_region(shape)
        rm = self.realmap
        inputs = CullInputs(
            position=np.stack([np.asarray(c) for c in rm.position_world], -1),
            normal=np.stack([np.asarray(c) for c in rm.normal_world], -1),
            plate=self.scene.capture.color,
            irradiance_lower=self._real_irradiance_lower(),
            real_radiance_max=float(self.scene.capture.color.max() / self.exposure),
            cones=self._cones[0],
            irradiance_max=self._cones[1],
            spheres=self.virtual.bounding_spheres(),
            footprint=self.virtual.screen_footprint(rm.intr, rm.cam_to_world, shape),
        )
        reach = self.filter.settings.max_radius_px + FILL_RADIUS_PX
        return cull_region(inputs, self.scene.cull, reach)

    def _real_irradiance_lower(self) -> np.ndarray:
        """``culling.real_irradiance_lower`` of one unculled frame of the current capture
        (seed 0), kept until the capture, the environment or the exposure changes: E_r does
        not depend on the virtual objects."""
        key = (id(self.realmap), id(self.table), self.exposure)
        if self._irradiance_lower is None or self._irradiance_lower[0] != key:
            buffers = self.trace(self.trace_settings(seed=0))
            e_r = to_numpy(buffers.E_dir_r + buffers.E_ind_r, self.realmap.shape_hw)
            self._irradiance_lower = (key, real_irradiance_lower(e_r))
        return self._irradiance_lower[1]

    def _build_filter(self) -> None:
        capture = self.scene.capture
        self.filter = AxisAlignedFilter(
            self.realmap.shape_hw,
            capture.intrinsics,
            capture.cam_to_world[:3, 3],
            self.direct_light,
            self.env_band,
            tuple(self.glossy_maps),
            FilterSettings(),
        )

    def _build_trace_scene(self) -> None:
        self.trace_scene = TraceScene(
            self.realmap,
            self.virtual,
            self.env,
            self.cam_radiance,
            self.glossy_maps,
            self.sun_luminance,
            self.real_world,
        )

    def set_capture(self, capture, surface: Surface | None = None) -> dict:
        """A new capture of the same scene (a sequence frame, a new photo): rebuilds what
        depends on it (map, exposure where the scene leaves it "auto", real geometry) and
        keeps the environment and virtual set-up; returns the stages' wall times (s)."""
        timings: dict[str, float] = {}
        self.scene = replace(self.scene, capture=capture)
        with stage_timer(timings, "real_world_map"):
            self.realmap = RealWorldMap(capture, self.scene.march, surface)
        self._build_capture_stages(capture.exposure, timings)
        return timings

    def set_environment(self, environment) -> dict:
        """A new or re-oriented environment map (``render.environment.Environment``): the
        sampler, table, bands, glossy maps and what reads them; exposure kept, unless the
        scene's is "auto" (estimated again under the new light). Returns wall times (s)."""
        timings: dict[str, float] = {}
        self.scene = replace(self.scene, environment=environment)
        self._build_environment(timings)
        self._build_capture_stages(self.scene.capture.exposure, timings)
        return timings

    def set_exposure(self, exposure: float) -> None:
        """The camera exposure in use (camera units per unit env radiance, > 0)."""
        self._build_capture_stages(float(exposure), {})

    def move_object(self, index: int, placement) -> None:
        """Place object ``index`` anew (``virtual.Placement``), in place: no reload."""
        self.virtual.move(index, placement)

    def set_objects(self, objects: list) -> dict:
        """Replace the virtual objects (added, removed, re-materialised): the virtual scene
        is rebuilt, a new Phong exponent gets its glossy map (timed apart as "glossy_map").
        Returns wall times (s)."""
        timings: dict[str, float] = {}
        self.scene = replace(self.scene, objects=list(objects))
        self._add_glossy_maps(timings)
        with stage_timer(timings, "virtual_scene"):
            self.virtual = VirtualScene(self.scene.objects)
        self._build_filter()
        self._build_trace_scene()
        return timings

    def normal_world(self) -> np.ndarray:
        """The real surface's unit normals in the world frame (H x W x 3)."""
        n = self.realmap.normal_cam @ self.scene.capture.cam_to_world[:3, :3].T
        return n.astype(np.float32)

    def trace_settings(
        self, seed: int | None = None, aa: int | None = None, secondary: int | None = None
    ) -> TraceSettings:
        """The scene's tracer settings with any of seed / aa / secondary overridden."""
        return replace(
            self.scene.trace, **{k: v for k, v in dict(seed=seed, aa=aa, secondary=secondary).items() if v is not None}
        )

    def trace(self, settings: TraceSettings, profile: dict | None = None, pixels=None) -> Buffers:
        """The two-mode tracer's per-pixel buffers, as Dr.Jit arrays (what ``render`` hands
        the filter stage); ``pixels``: the row-major pixel indices to trace (default all)."""
        return tracer.trace(self.trace_scene, settings, profile, pixels, self.tiling)

    def _shadowed_bounce(self, settings: TraceSettings, device_buffers: Buffers, buffers: Buffers, profile=None):
        """(device, NumPy) buffers with the virtual pixels' bounce light traced again from real
        pixels that carry this frame's E_rv / E_r (``tracer.bounce``)."""
        virtual_px = np.flatnonzero(buffers.M.ravel() < 1.0).astype(np.uint32)
        if virtual_px.size == 0:
            return device_buffers, buffers
        scene = bounce.shadowed_scene(self.trace_scene, irradiance_ratio(buffers))
        again = tracer.trace(scene, settings, profile, virtual_px, self.tiling)
        merged = bounce.merge_bounce(device_buffers, again, device_buffers.M < 1.0)
        shape = self.realmap.shape_hw
        host = {
            k: to_numpy(getattr(merged, k), shape, SPECS[k].dtype)
            for k in bounce.BOUNCE_BUFFERS
            if getattr(merged, k) is not None
        }
        return merged, replace(buffers, **host)

    def render(
        self,
        seed: int | None = None,
        filtered: bool = True,
        aa: int | None = None,
        secondary: int | None = None,
        profile: dict | None = None,
        cull: bool | None = None,
        history: TemporalAccumulator | None = None,
    ) -> Frame:
        """One frame; ``profile``: where given, the tracer's and the filter's sections' wall
        times (s) are added to it (``bench --profile``); ``cull``: trace only where the
        objects can change the picture (``render.culling``; default: the scene's setting);
        ``history``: a sequence's temporal stage, which accumulates the buffers over the frames
        it was given before and narrows the filter with their sample count (``render.temporal``)."""
        settings = self.trace_settings(seed, aa, secondary)
        timings: dict[str, float] = {}
        with stage_timer(timings, "cull"):
            # A temporal history reads every pixel: untraced ones would enter it as zeros.
            wanted = (self.scene.cull.enabled if cull is None else cull) and history is None
            region = self.cull_region() if wanted else None
        with stage_timer(timings, "trace"):
            device_buffers = self.trace(settings, profile, None if region is None else region.traced)
            buffers = to_numpy_buffers(device_buffers, self.realmap.shape_hw)
        if settings.shadowed_bounce and not self.virtual.empty:
            with stage_timer(timings, "bounce"):
                device_buffers, buffers = self._shadowed_bounce(settings, device_buffers, buffers, profile)
        traced, spp = buffers, None
        if history is not None:
            with stage_timer(timings, "temporal"):
                view = View(self.scene.capture.intrinsics, self.scene.capture.cam_to_world)
                placements = [o.placement.matrix() for o in self.virtual.objects]
                buffers, spp = history(traced, view, settings.aa * settings.secondary, placements)
                device_buffers = buffers
        aovs: dict[str, np.ndarray] = {}
        with stage_timer(timings, "filter"):
            fbuf = buffers
            if filtered:  # the filter reads the tracer's buffers where they are
                smoothed, aovs = self.filter(device_buffers, profile, spp)
                fbuf = replace(buffers, **smoothed)
        with stage_timer(timings, "composite"):
            influence = None if region is None else region.influence
            image, layers = composite(fbuf, self.scene.capture.color, self.exposure, influence)
        return Frame(
            composite=image,
            buffers=traced,
            filtered=fbuf,
            layers=layers,
            filter_aovs=aovs,
            exposure=float(self.exposure),
            timings_s={**self.setup_timings, **timings},
            culled=np.zeros(self.realmap.shape_hw, bool) if region is None else ~region.influence,
            settings={
                "aa": settings.aa,
                "secondary": settings.secondary,
                "seed": settings.seed,
                "filtered": filtered,
                "exposure": float(self.exposure),
                "exposure_source": "auto" if self.scene.capture.exposure is None else "scene",
                "environment_band": self.env_band,
                "sun_luminance": self.sun_luminance,
                "filter": vars(self.filter.settings),
                "march": vars(self.scene.march),
                "real_geometry": vars(self.scene.geometry),
                "planes": len(self.real_geometry.planes) if self.real_geometry else 0,
            },
        )


def render(scene, seed: int | None = None, filtered: bool = True) -> Frame:
    """Render one frame of ``scene`` (set-up included)."""
    return Renderer(scene).render(seed=seed, filtered=filtered)
