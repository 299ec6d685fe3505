"""Kernels are compiled once: after a first edit of each kind, a new camera pose (a sequence
frame) and a moved object (a new filter window) launch only kernels Dr.Jit already holds, as
their sizes and the pose enter as kernel parameters, not literals (``dr.opaque``)."""

from __future__ import annotations

import time
from dataclasses import replace

import drjit as dr
import numpy as np

from mixray import Renderer
from mixray.eval.synthetic import plane_capture
from mixray.io.scene_file import Scene
from mixray.render.camera import Intrinsics
from mixray.render.environment import constant_environment
from mixray.render.tracer import TraceSettings
from mixray.render.virtual import Placement

from ..helpers import FLOOR_Y, pitched_pose, sphere


def launched_kernels(fn) -> list[dict]:
    """The kernel launches of ``fn()`` (Dr.Jit's kernel history)."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # clear
    try:
        fn()
        dr.sync_thread()
        return [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def test_new_pose_and_moved_object_compile_no_kernel():
    intr = Intrinsics(40.0, 40.0, 24.0, 18.0)
    capture = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pitched_pose(50))
    renderer = Renderer(
        Scene(
            capture,
            constant_environment(),
            [sphere([0, 0.8, 1.0], 0.1, (0.5, 0.5, 0.5))],
            TraceSettings(aa=4, secondary=4),
        )
    )
    renderer.render(seed=0)
    renderer.render(seed=1)  # every kernel of a frame compiled and held

    def new_frame(pitch_deg, x_m, shift):
        pose = pitched_pose(pitch_deg)
        pose[0, 3] = x_m
        moved = plane_capture([0, FLOOR_Y, 0], [0, -1, 0], intr, 48, 36, cam_to_world=pose)
        renderer.set_capture(replace(moved, exposure=capture.exposure))
        renderer.move_object(0, Placement(shift))  # a new footprint and filter window
        renderer.render(seed=2)

    new_frame(47, 0.05, (0.1, -0.05, 0.1))  # the edits' own first kernels (Mitsuba's shape update)
    kernels = launched_kernels(lambda: new_frame(44, -0.03, (-0.12, 0.02, 0.2)))
    assert kernels, "no kernel launched: the history is not recorded"
    misses = [k for k in kernels if not k.get("cache_hit", True)]
    assert not misses, f"{len(misses)} of {len(kernels)} kernels compiled anew"
    assert np.isfinite(renderer.render(seed=3).composite).all()


def test_arrays_from_numpy_compile_one_kernel_whatever_their_alignment():
    """Two float arrays that start 4 and 64 bytes past a 64-byte boundary, read as vectors
    by the same expression: mapped straight from NumPy they compile two kernels (Dr.Jit
    compiles for the address's alignment; were that to change, ``device_copy`` would be
    needless), copied by ``device_copy`` the second reuses the first's."""
    import mitsuba as mi

    from mixray.render.device import ALIGNMENT_BYTES, device_copy

    n = 4096
    buffer = np.empty(n * 4 + 3 * ALIGNMENT_BYTES, np.uint8)
    start = -buffer.ctypes.data % ALIGNMENT_BYTES

    def at(offset):  # n floats ``offset`` bytes past a 64-byte boundary
        return buffer[start + offset : start + offset + n * 4].view(np.float32)

    def second_launch(make, scale):  # the kernel of one expression over the second array
        kernels = []
        for offset in (4, 64):
            x = make(at(offset))
            kernels += launched_kernels(lambda x=x: dr.eval(x * scale + 0.5772))
        assert len(kernels) == 2
        return kernels[1]

    # Constants no kernel of this process or of Dr.Jit's disk cache has held yet.
    fresh = 1.0 + (time.time_ns() % 10**9) * 1e-9
    assert not second_launch(mi.Float, fresh).get("cache_hit", True)  # the premise
    assert second_launch(lambda a: device_copy(a, mi.Float), fresh + 1.0).get("cache_hit", False)
