"""Hypothesis profiles for the fuzz suite and its case counter.

``MIXRAY_FUZZ=long`` selects the long run (LONG_FACTOR times the CI cases); the default
"ci" profile is derandomized (the same cases every run) without deadlines. Each case's
outcome is counted by kind and written to out/fuzz_summary.json (or MIXRAY_FUZZ_SUMMARY)
at the end of the session.
"""

from __future__ import annotations

import json
import os
from collections import Counter

from hypothesis import HealthCheck, settings

from ..helpers import REPO

PROFILE = os.environ.get("MIXRAY_FUZZ", "ci")
LONG_FACTOR = 25  # long run: >= 50,000 parse/load cases (the render cases: RENDER_LONG_FACTOR)
_COMMON = dict(
    deadline=None,
    derandomize=True,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
settings.register_profile("ci", **_COMMON)
settings.register_profile("long", **_COMMON)
settings.load_profile(PROFILE)

OUTCOMES: Counter = Counter()  # (property, outcome) -> cases


def cases(ci: int, long_factor: int = LONG_FACTOR) -> int:
    """Examples for a property: ``ci`` in the CI profile, ``long_factor`` times as many in the long one."""
    return ci * long_factor if PROFILE == "long" else ci


def pytest_sessionfinish(session, exitstatus):
    if not OUTCOMES:
        return
    by_property: dict = {}
    for (prop, outcome), n in sorted(OUTCOMES.items()):
        by_property.setdefault(prop, {})[outcome] = n
    totals = Counter()
    for (_, outcome), n in OUTCOMES.items():
        totals[outcome] += n
    summary = {
        "profile": PROFILE,
        "cases": sum(totals.values()),
        "by_outcome": dict(totals),
        "by_property": by_property,
    }
    path = os.environ.get("MIXRAY_FUZZ_SUMMARY", os.path.join(REPO, "out", f"fuzz_summary_{PROFILE}.json"))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as fh:
        json.dump(summary, fh, indent=2)
    print(f"\nfuzz cases: {summary['cases']} {dict(totals)} -> {path}")
