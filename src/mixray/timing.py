"""Wall-clock timing of Dr.Jit work, which runs asynchronously: every clock read is synchronised."""

from __future__ import annotations

import time
from contextlib import contextmanager, nullcontext

import drjit as dr


@contextmanager
def stage_timer(timings: dict, name: str):
    """Add the block's wall time (seconds) to ``timings[name]``."""
    dr.sync_thread()
    t0 = time.perf_counter()
    yield
    dr.sync_thread()
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0


def section(profile: dict | None, name: str):
    """``stage_timer`` into ``profile`` when profiling (``bench --profile``), else nothing:
    the synchronisation it needs would cost the unprofiled run its overlap."""
    return stage_timer(profile, name) if profile is not None else nullcontext()


def warm_times(fn, repeats: int) -> tuple[list[float], object]:
    """(wall times in seconds of ``repeats`` calls of ``fn``, the last call's result), after
    one untimed call that compiles its kernels (Dr.Jit caches them on disk)."""
    result = fn()
    times = []
    for _ in range(repeats):
        t: dict = {}
        with stage_timer(t, "run"):
            result = fn()
        times.append(t["run"])
    return times, result
