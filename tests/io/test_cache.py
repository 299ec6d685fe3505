"""The on-disk cache of environment-only set-up: a hit returns what the function computed,
a new argument or MIXRAY_CACHE=off recomputes, a corrupt entry is recomputed."""

from __future__ import annotations

import numpy as np

from mixray.io import cache

CALLS = []


@cache.disk_cached
def slow_sum(values: np.ndarray, scale: float = 1.0) -> np.ndarray:
    CALLS.append(1)
    return values.sum(axis=0) * scale


def test_hit_miss_and_off(tmp_path, monkeypatch):
    monkeypatch.setenv("MIXRAY_CACHE", str(tmp_path))
    CALLS.clear()
    a = np.arange(12.0).reshape(4, 3)
    first = slow_sum(a, scale=2.0)
    again = slow_sum(a.copy(), scale=2.0)  # equal content, another array: a hit
    assert len(CALLS) == 1 and np.array_equal(first, again)
    slow_sum(a, scale=3.0)
    a2 = a.copy()
    a2[0, 0] += 1e-9
    slow_sum(a2, scale=2.0)
    assert len(CALLS) == 3  # any change in an argument misses
    for entry in tmp_path.glob("slow_sum-*.pkl"):
        entry.write_bytes(b"not a pickle")
    assert np.array_equal(slow_sum(a, scale=2.0), first) and len(CALLS) == 4
    monkeypatch.setenv("MIXRAY_CACHE", "off")
    slow_sum(a, scale=2.0)
    assert len(CALLS) == 5
    assert not list(tmp_path.glob("*.tmp"))  # no staging file left behind


def test_environment_power_from_the_cache_is_the_computed_one(tmp_path, monkeypatch):
    from mixray.render.spectrum import environment_power

    monkeypatch.setenv("MIXRAY_CACHE", str(tmp_path))
    radiance = np.random.default_rng(0).gamma(1.0, 1.0, (32, 64, 3)).astype(np.float32)
    computed = environment_power(radiance)
    assert len(list(tmp_path.glob("environment_power-*.pkl"))) == 1
    assert np.array_equal(environment_power(radiance), computed)
