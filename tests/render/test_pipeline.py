"""The renderer's data flow (render.pipeline) and the public API on ``mixray``."""

from __future__ import annotations

from importlib.metadata import version

import numpy as np

import mixray
from mixray.render.buffers import to_numpy_buffers
from mixray.render.composite import composite
from mixray.render.filtering.plan import AOV_BUFFERS

from ..helpers import write_scene


def test_public_api_and_the_bundled_demo():
    """The names the README promises resolve on ``mixray`` (imported on first use); the
    version is the installed distribution's; the bundled demo scene (package data, found
    without the repository's examples/) loads: a 640 x 480 capture, one object, its HDR
    inside the package."""
    for name in ("load_scene", "Scene", "Renderer", "Frame", "render", "InputError", "demo_scene_path"):
        assert getattr(mixray, name) is not None, name
    assert mixray.__version__ == version("mixray")
    path = mixray.demo_scene_path()
    scene = mixray.load_scene(path)
    assert scene.capture.shape == (480, 640) and len(scene.objects) == 1
    assert scene.environment.path.startswith(str(path.parent))


def test_frame_holds_the_tracers_buffers_and_the_filtered_ones(tmp_path):
    """A frame's ``buffers`` are the tracer's (Renderer.trace at the same seed, to the bit);
    unfiltered, ``filtered`` is the same object and the composite is composite(buffers);
    filtered, ``filtered`` differs from ``buffers`` only in the filter's outputs (AOV_BUFFERS
    and M), and the composite is composite(filtered)."""
    scene = mixray.load_scene(write_scene(tmp_path, render={"aa": 4, "secondary": 4}))
    r = mixray.Renderer(scene)
    raw = r.render(seed=2, filtered=False)
    traced = to_numpy_buffers(r.trace(r.trace_settings(seed=2)), r.realmap.shape_hw).as_dict()
    assert all(np.array_equal(v, traced[k]) for k, v in raw.buffers.as_dict().items())
    assert raw.filtered is raw.buffers and not raw.filter_aovs
    assert np.array_equal(raw.composite, composite(raw.buffers, scene.capture.color, raw.exposure)[0])
    frame = r.render(seed=2, filtered=True)
    changed = {k for k, v in frame.buffers.as_dict().items() if not np.array_equal(v, getattr(frame.filtered, k))}
    assert changed and changed <= set(AOV_BUFFERS) | {"M"}
    assert np.array_equal(frame.composite, composite(frame.filtered, scene.capture.color, frame.exposure)[0])
