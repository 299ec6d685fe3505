"""Render under hostile inputs: each case writes a tiny scene (16 x 12 or 24 x 16, so the
kernels compile once per size and are cached on disk) and runs ``mixray render`` in a
subprocess with a time limit. It passes iff it exits 0 with every output written, or
exits non-zero with one ``error:`` line naming the file, no traceback, and no output
file in its folder; a hang past the limit fails."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from hypothesis import Phase, given, settings

from .conftest import OUTCOMES, PROFILE, cases
from .scenes import scene_case

MIXRAY = os.path.join(os.path.dirname(sys.executable), "mixray")
TIME_LIMIT_S = 120  # a warm 24 x 16 frame renders in a few seconds; the first compiles its kernels
WORKERS = 2
RENDER_LONG_FACTOR = 10  # 500 render cases in the long run


def render_case(files: dict[str, bytes], scene: str, root: str) -> tuple[str, str]:
    """(outcome, problem) of one case in a folder under ``root``; problem is '' if it passed."""
    folder = tempfile.mkdtemp(dir=root)
    for name, data in files.items():
        with open(os.path.join(folder, name), "wb") as fh:
            fh.write(data)
    out = os.path.join(folder, "out")
    try:
        run = subprocess.run(
            [MIXRAY, "render", os.path.join(folder, scene), "--out", out],
            capture_output=True,
            text=True,
            timeout=TIME_LIMIT_S,
            errors="replace",
        )
    except subprocess.TimeoutExpired:
        return "hang", f"no exit within {TIME_LIMIT_S} s ({folder})"
    left = sorted(os.listdir(out)) if os.path.isdir(out) else []
    if run.returncode == 0:
        with open(os.path.join(out, "report.json")) as fh:
            expected = sorted(json.load(fh)["files"])
        return ("rendered", "") if left == expected else ("incomplete", f"{folder}: wrote {left}, expected {expected}")
    errors = [line for line in run.stderr.splitlines() if line.startswith("error: ")]
    if "Traceback" in run.stderr or len(errors) != 1:
        return "traceback", f"{folder}: exit {run.returncode}, stderr {run.stderr[-2000:]!r}"
    if left:
        return "partial", f"{folder}: failed ({errors[0]}) but left {left}"
    named = errors[0][len("error: ") :].split(": ", 1)[0]
    if not (os.path.isabs(named) and named.startswith(folder)):
        return "unnamed", f"{folder}: the error names no file of the case: {errors[0]!r}"
    return "InputError", ""


def generated(strategy, n: int) -> list:
    """``n`` examples of ``strategy`` as the derandomized profile draws them (the same every
    run), so that the cases can run concurrently rather than one hypothesis example at a time."""
    out = []

    @settings(max_examples=n, phases=[Phase.generate])
    @given(strategy)
    def gather(case):
        out.append(case)

    gather()
    return out


@pytest.mark.slow
def test_render_cases(tmp_path_factory):
    """Hostile scenes rendered, WORKERS subprocesses at a time."""
    batch = generated(scene_case(render_safe=True), cases(50, RENDER_LONG_FACTOR))
    root = str(tmp_path_factory.mktemp("render"))
    t0 = time.perf_counter()
    with ThreadPoolExecutor(WORKERS) as pool:
        results = list(pool.map(lambda case: render_case(*case, root), batch))
    wall = time.perf_counter() - t0
    for outcome, _ in results:
        OUTCOMES[("render", outcome)] += 1
    print(f"\nrender cases ({PROFILE}): {len(results)} in {wall:.1f} s wall, {WORKERS} at a time")
    problems = [p for _, p in results if p]
    assert not problems, "\n".join(problems)
    assert len(results) >= cases(50, RENDER_LONG_FACTOR) and any(
        o == "rendered" for o, _ in results
    )  # not all refusals
