"""The data flow, stage by stage: capture -> real-world map -> two-mode tracer -> buffers ->
bandwidth + filter -> composite. ``Renderer`` keeps the per-scene set-up (map, environment
table, virtual scene) so repeated frames (benchmarks, seeds) do not redo it."""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from .buffers import to_numpy_buffers
from .composite import composite, estimate_exposure
from .envmap import EnvSampler, GlossyMap
from .filter import AxisAlignedFilter, FilterSettings, bright_threshold, environment_power, filtered_direct_light, power_band
from .realworld import RealWorldMap, Surface
from .scene import Scene
from . import tracer
from .tracer import TraceSettings
from .virtual import VirtualScene


@dataclass
class Frame:
    composite: np.ndarray  # H x W x 3 float32, linear camera units
    buffers: dict[str, np.ndarray]  # unfiltered tracer buffers, see buffers.BUFFER_DOCS
    filtered: dict[str, np.ndarray]  # buffers after the filter stage
    layers: dict[str, np.ndarray]  # virtual_rgba (premultiplied), matte
    filter_aovs: dict[str, np.ndarray]  # band_<buffer> (rad / m), sigma_px_<buffer>
    exposure: float
    timings_s: dict[str, float] = field(default_factory=dict)
    settings: dict = field(default_factory=dict)


@contextmanager
def timed(timings: dict, name: str):
    """Wall time of a stage; Dr.Jit is asynchronous, so synchronise before reading the clock."""
    import drjit as dr

    dr.sync_thread()
    t0 = time.perf_counter()
    yield
    dr.sync_thread()
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0


class Renderer:
    def __init__(self, scene: Scene, env_source: str = "table", surface: Surface | None = None):
        """``surface``: the real surface of the frame (a sequence's fused map); by default
        the single-frame map of ``scene.capture``."""
        from . import backend

        backend.ensure_variant()
        self.scene = scene
        self.setup_timings: dict[str, float] = {}
        with timed(self.setup_timings, "real_world_map"):
            self.realmap = RealWorldMap(scene.capture, scene.march, surface)
        with timed(self.setup_timings, "environment_table"):
            self.sampler = EnvSampler(scene.environment)
            # A sun is split off (filter.bright_threshold): its own strata of the table, its
            # own buffers (E_sun_*), left unfiltered; not with fresh samples, whose count of
            # sun samples per pixel varies.
            self.bright_luminance = bright_threshold(scene.environment.radiance) if env_source == "table" else None
            self.table = self.sampler.table(seed=scene.trace.seed, bright_luminance=self.bright_luminance,
                                            strata=scene.trace.aa * scene.trace.secondary)
            # "fresh": independent samples from the continuous density (the paper's baseline).
            self.env = self.table if env_source == "table" else self.sampler
        with timed(self.setup_timings, "environment_band"):
            radiance = scene.environment.radiance
            power = environment_power(radiance)
            self.env_band = power_band(power)
            self.direct_band, self.irradiance = filtered_direct_light(radiance, power, self.table, self.bright_luminance)
            # Per Phong exponent of the scene: the tracer returns the lobe's unoccluded
            # expectation from its first moment (the filter's demodulator for L_glossy).
            self.glossy_maps = {n: GlossyMap(scene.environment, n)
                                for n in {o.material.exponent for o in scene.objects if o.material.glossy}}
        self.filter = AxisAlignedFilter(self.realmap.shape_hw, scene.capture.intrinsics, scene.capture.cam_to_world[:3, 3],
                                        self.direct_band, self.irradiance, self.env_band, tuple(self.glossy_maps),
                                        FilterSettings())
        with timed(self.setup_timings, "virtual_scene"):
            self.virtual = VirtualScene(scene.objects)
        with timed(self.setup_timings, "exposure"):
            self.exposure = scene.capture.exposure
            if self.exposure is None:
                self.exposure = estimate_exposure(scene.capture.color, self.normal_world(), self.table)
            self.cam_radiance = self.realmap.radiance_env_units(self.exposure)

    def normal_world(self) -> np.ndarray:
        n = self.realmap.normal_cam @ self.scene.capture.cam_to_world[:3, :3].T
        return n.astype(np.float32)

    def filter_buffers(self, buffers: dict) -> tuple[dict, dict]:
        """Bandwidth + filter stage on the tracer's buffers (Dr.Jit arrays, as ``render``
        passes them, or numpy copies): (filtered irradiance buffers, band / sigma AOVs), numpy."""
        return self.filter(buffers)

    def trace_settings(self, seed: int | None = None, aa: int | None = None, secondary: int | None = None) -> TraceSettings:
        """The scene's tracer settings with any of seed / aa / secondary overridden."""
        return replace(self.scene.trace, **{k: v for k, v in dict(seed=seed, aa=aa, secondary=secondary).items()
                                            if v is not None})

    def trace(self, settings: TraceSettings) -> dict:
        """The two-mode tracer's per-pixel buffers, as Dr.Jit arrays (what ``render`` hands
        the filter stage)."""
        return tracer.trace(self.realmap, self.virtual, self.env, self.cam_radiance, settings, self.glossy_maps,
                            self.bright_luminance)

    def render(self, seed: int | None = None, filtered: bool = True, aa: int | None = None,
               secondary: int | None = None) -> Frame:
        settings = self.trace_settings(seed, aa, secondary)
        timings: dict[str, float] = {}
        with timed(timings, "trace"):
            device_buffers = self.trace(settings)
            buffers = to_numpy_buffers(device_buffers, self.realmap.shape_hw)
        aovs: dict[str, np.ndarray] = {}
        with timed(timings, "filter"):
            fbuf = dict(buffers)
            if filtered:  # the filter reads the tracer's buffers where they are
                smoothed, aovs = self.filter_buffers(device_buffers)
                fbuf.update(smoothed)
        with timed(timings, "composite"):
            out = composite(fbuf, self.scene.capture.color, self.exposure)
        return Frame(
            composite=out["composite"], buffers=buffers, filtered=fbuf,
            layers={"virtual_rgba": out["virtual_rgba"], "matte": out["matte"]}, filter_aovs=aovs,
            exposure=float(self.exposure), timings_s={**self.setup_timings, **timings},
            settings={"aa": settings.aa, "secondary": settings.secondary, "seed": settings.seed,
                      "filtered": filtered, "exposure": float(self.exposure),
                      "exposure_source": "auto" if self.scene.capture.exposure is None else "scene",
                      "environment_band": self.env_band, "sun_luminance": self.bright_luminance,
                      "filter": vars(self.filter.settings),
                      "march": vars(self.scene.march)},
        )


def render(scene: Scene, seed: int | None = None, filtered: bool = True) -> Frame:
    """Render one frame of ``scene`` (set-up included)."""
    return Renderer(scene).render(seed=seed, filtered=filtered)
