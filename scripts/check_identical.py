"""Renders the demo and eval-filter's three scenes at a fixed seed and saves every buffer,
or compares two such snapshots array by array (restructurings must keep them identical).

    python scripts/check_identical.py save SCENE_DIR out/before.npz
    python scripts/check_identical.py compare out/before.npz out/after.npz [--rename old=new ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

SCENES = ("scene.toml", "scene_sun.toml", "scene_glossy.toml")


def as_dict(x) -> dict:
    """A frame's buffer set as name -> array, whatever container holds it."""
    if isinstance(x, dict):
        return {k: v for k, v in x.items() if v is not None}
    if hasattr(x, "as_dict"):
        return x.as_dict()
    return {f.name: getattr(x, f.name) for f in dataclasses.fields(x) if getattr(x, f.name) is not None}


def save_one(scene_path: str, name: str, path: str) -> None:
    """One scene's frame at seed 0, every buffer group, into ``path``."""
    import mixray

    frame = mixray.Renderer(mixray.load_scene(scene_path)).render(seed=0)
    arrays = {f"{name}/composite": frame.composite}
    for group in ("buffers", "filtered", "layers", "filter_aovs"):
        for k, v in as_dict(getattr(frame, group)).items():
            arrays[f"{name}/{group}/{k}"] = np.asarray(v)
    np.savez_compressed(path, **arrays)


def save(scene_dir: str, path: str) -> None:
    """Each scene rendered in a process of its own (several scenes in one process were seen
    to vary in their last bits from one process to the next), then saved together."""
    import os
    import subprocess
    import tempfile

    arrays = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in SCENES:
            part = os.path.join(tmp, "part.npz")
            subprocess.run([sys.executable, __file__, "save-one", f"{scene_dir}/{name}", name, part], check=True)
            with np.load(part) as data:
                arrays.update({k: data[k] for k in data.files})
    np.savez_compressed(path, **arrays)
    print(f"saved {len(arrays)} arrays to {path}")


def compare(before: str, after: str, renames: list[str]) -> int:
    a, b = np.load(before), np.load(after)
    rename = dict(r.split("=", 1) for r in renames)

    def mapped(key):
        parts = key.split("/")
        parts[-1] = rename.get(parts[-1], parts[-1])
        return "/".join(parts)

    worst, bad = 0.0, 0
    for key in sorted(a.files):
        new = mapped(key)
        if new not in b.files:
            print(f"missing after: {key}")
            bad += 1
            continue
        x, y = a[key].astype(np.float64), b[new].astype(np.float64)
        if x.shape != y.shape:
            print(f"shape {key}: {x.shape} vs {y.shape}")
            bad += 1
            continue
        if np.array_equal(x, y, equal_nan=True):
            continue
        finite = np.isfinite(x) & np.isfinite(y)
        scale = max(float(np.abs(x[finite]).max()) if finite.any() else 0.0, 1e-30)
        dev = float(np.abs(x[finite] - y[finite]).max()) / scale if finite.any() else np.inf
        same_inf = np.array_equal(~finite & np.isinf(x), ~finite & np.isinf(y))
        worst = max(worst, dev)
        print(f"differs {key}: max |a - b| / max |a| = {dev:.3g}{'' if same_inf else ', non-finite entries differ'}")
        bad += dev > 1e-6 or not same_inf
    extra = sorted(set(b.files) - {mapped(k) for k in a.files})
    for key in extra:
        print(f"new after: {key}")
    print(f"{len(a.files)} arrays compared; {bad} over 1e-6 relative; worst {worst:.3g}")
    return 1 if bad else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save")
    s.add_argument("scene_dir")
    s.add_argument("path")
    o = sub.add_parser("save-one")
    o.add_argument("scene_path")
    o.add_argument("name")
    o.add_argument("path")
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--rename", action="append", default=[])
    args = p.parse_args(argv)
    if args.cmd == "save":
        save(args.scene_dir, args.path)
        return 0
    if args.cmd == "save-one":
        save_one(args.scene_path, args.name, args.path)
        return 0
    return compare(args.before, args.after, args.rename)


if __name__ == "__main__":
    sys.exit(main())
