"""Whole-process timings for ``mixray bench``: a child's wall time and peak memory, and the
whole ``mixray render`` command against the whole Mitsuba peer script
(``scripts/peer_render.py``) on a capture neither has seen."""

from __future__ import annotations

import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# The peer script lives in the repository, beside the package's source tree.
PEER_SCRIPT = Path(__file__).resolve().parents[3] / "scripts" / "peer_render.py"
PERTURBED_PIXELS = 64  # colour values nudged by one 8-bit step in each copy of the capture


@dataclass
class ChildRun:
    """One finished child process: exit code, wall time (s, start to reaped) and its
    output streams."""

    returncode: int
    wall_s: float
    stdout: str
    stderr: str

    def error(self) -> str | None:
        """None on success, else the exit code and the last line the child wrote to stderr."""
        if self.returncode == 0:
            return None
        lines = [line for line in self.stderr.splitlines() if line.strip()]
        return f"exit code {self.returncode}: {lines[-1] if lines else 'no message'}"


def run_child(cmd: list[str], timeout_s: float = 1800.0) -> ChildRun:
    """Run ``cmd`` to its end (killed after ``timeout_s``), timed from outside."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        timer = threading.Timer(timeout_s, proc.kill)
        timer.start()
        try:
            proc.wait()
        finally:
            timer.cancel()
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        return ChildRun(proc.returncode, wall, out.read(), err.read())


def own_peak_rss_gib() -> float:
    """This process's peak resident memory (GiB): Linux's VmHWM, the high-water mark of
    its own address space. Not getrusage's ru_maxrss, which on Linux also carries the
    high-water mark of the process that spawned it (a child of a 4 GiB bench reports
    4 GiB); elsewhere ru_maxrss (bytes on macOS)."""
    try:
        with open("/proc/self/status") as fh:
            kib = next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
        return kib / 2**20
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**30


def unseen_copy(scene_path: str, dest: str, k: int) -> str:
    """A copy of the scene file's folder under ``dest``, its colour image nudged (one 8-bit
    step at PERTURBED_PIXELS pixels chosen by ``k``), so that no cache keyed on the
    capture's content has seen it; returns the copied scene file. The scene's [capture]
    colour must be a PNG or JPEG inside its folder."""
    import imageio.v3 as iio

    scene_path = os.path.abspath(scene_path)
    folder = os.path.dirname(scene_path)
    with open(scene_path, "rb") as fh:
        color = tomllib.load(fh).get("capture", {}).get("color")
    if color is None:
        raise ValueError(f"{scene_path}: no [capture] colour image to copy")
    rel = os.path.relpath(os.path.normpath(os.path.join(folder, color)), folder)
    if rel.startswith("..") or not rel.lower().endswith((".png", ".jpg", ".jpeg")):
        raise ValueError(f"{scene_path}: capture.color must be a PNG or JPEG inside the scene's folder, got {color}")
    target = os.path.join(os.path.abspath(dest), f"capture_{k}")
    if os.path.commonpath([folder, target]) == folder:
        raise ValueError(f"{dest}: the copies must lie outside the scene's folder {folder}")
    shutil.copytree(folder, target, dirs_exist_ok=True)
    image = np.array(iio.imread(os.path.join(target, rel)))
    rng = np.random.default_rng(k)
    flat = image.reshape(-1)
    idx = rng.choice(flat.size, PERTURBED_PIXELS, replace=False)
    top = np.iinfo(image.dtype).max
    flat[idx] = np.where(flat[idx] < top, flat[idx] + 1, flat[idx] - 1)
    iio.imwrite(os.path.join(target, rel), image)
    return os.path.join(target, os.path.basename(scene_path))


def mixray_command() -> list[str]:
    """The ``mixray`` console script beside this interpreter, else ``python -m mixray.cli``."""
    script = Path(sys.executable).with_name("mixray")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "mixray.cli"]


def command_timings(scene_path: str, runs: int, device: str = "cpu") -> dict:
    """``command_s``: the whole ``mixray render`` process (default outputs) and
    ``peer_command_s``: the whole ``scripts/peer_render.py`` process (16 spp, one PNG), each
    on a fresh unseen copy of the capture, alternated, after one untimed pair that warms
    the kernel caches; medians of ``runs`` each, and the median of the pairs' ratios."""
    if not PEER_SCRIPT.is_file():
        return {"command_s": None, "command_note": f"{PEER_SCRIPT} not found (the bench runs from a repository)"}
    with tempfile.TemporaryDirectory(prefix="mixray-command-") as tmp:
        try:
            scenes = [unseen_copy(scene_path, tmp, k) for k in range(runs + 1)]
        except ValueError as exc:
            return {"command_s": None, "command_note": str(exc)}
        ours, peers = [], []
        for k, scene in enumerate(scenes):
            out = os.path.join(tmp, f"out_{k}")
            ours.append(run_child([*mixray_command(), "render", scene, "--out", out, "--device", device]))
            if ours[-1].returncode == 0 and not os.path.isfile(os.path.join(out, "composite.png")):
                ours[-1].returncode, ours[-1].stderr = -1, "no composite.png written"
            peer_cmd = [sys.executable, str(PEER_SCRIPT), scene, "--out", os.path.join(out, "peer.png")]
            peers.append(run_child([*peer_cmd, "--device", device]))
    failed = next((r.error() for r in ours + peers if r.error()), None)
    if failed:
        return {"command_s": None, "command_note": failed}
    ours, peers = ours[1:], peers[1:]  # the warm-up pair
    return {
        "command_s": statistics.median(r.wall_s for r in ours),
        "command_s_all": [r.wall_s for r in ours],
        "peer_command_s": statistics.median(r.wall_s for r in peers),
        "peer_command_s_all": [r.wall_s for r in peers],
        "command_vs_peer": statistics.median(a.wall_s / b.wall_s for a, b in zip(ours, peers)),
        "command": "mixray render SCENE --out OUT (default outputs), on an unseen copy of the capture",
        "peer_command": "python scripts/peer_render.py SCENE --out OUT/peer.png (16 spp)",
    }
