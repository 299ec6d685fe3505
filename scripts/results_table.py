#!/usr/bin/env python3
"""Rewrite README.md's results table from the benchmark JSON files committed under docs/.

    python3 scripts/results_table.py           # rewrite the table between the markers
    python3 scripts/results_table.py --check   # exit 1 if README.md is out of date

The table sits between ``<!-- results:begin -->`` and ``<!-- results:end -->``. Its rows
come from ``docs/eval_filter.json`` (``mixray eval-filter``) and, where they exist,
``docs/eval.json`` (``mixray eval``), ``docs/bench.json`` (``mixray bench``),
``docs/eval_seq.json`` (``mixray eval-seq``) and ``docs/viewer.json`` (``mixray bench
--viewer``); a missing file leaves its rows out. Each table is followed by a line naming the command and the file.
Standard library only (Python 3.11).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"

# The commands that write the committed files (docs/benchmarks.md).
COMMANDS = {
    "eval_filter.json": "mixray eval-filter --json docs/eval_filter.json --plots docs --repeats 15",
    "eval.json": "mixray eval --data examples/groundtruth --real-geometry screen,hybrid,hybrid+planes "
    "--json docs/eval.json --report docs/eval",
    "bench.json": "mixray bench --json docs/bench.json --profile --scaling",
    "eval_seq.json": "mixray eval-seq --json docs/eval_seq.json --video out/eval_seq.mp4 --plots docs",
    "viewer.json": "mixray bench --viewer --json docs/viewer.json --sequence examples/tum_fr1_360/scene.toml",
}
# eval-filter's scenes (variants of the demo); eval's ground-truth scenes keep their names.
FILTER_SCENES = {"desk": "desk (demo)", "sun": "sun (quarry_01)", "glossy": "glossy Spot"}


def _load(docs: Path, name: str) -> dict | None:
    path = docs / name
    if not path.is_file():
        return None
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def _num(x, digits: int = 3) -> str:
    """``digits`` significant figures (trailing zeros kept), or a dash for a missing value."""
    if x is None:
        return "-"
    text = f"{float(x):#.{digits}g}"
    return text.removesuffix(".")


def _seconds(x) -> str:
    return "-" if x is None else f"{float(x):.3f} s"


def _seed_text(seeds: list[int]) -> str:
    """eval-filter's --seeds argument for a list of seeds: 'A-B' when consecutive, else 'A,B,C'."""
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(str(x) for x in seeds)


def _machine(data: dict) -> str:
    if data.get("machine"):
        return f" Machine: {data['machine']}."
    return f" Backend: {data['variant']}." if data.get("variant") else ""


def eval_filter_table(data: dict) -> list[str]:
    columns = [
        "scene",
        "**filtered 16**",
        "unfiltered 16",
        "unfiltered 1024",
        "OIDN 16",
        "filtered 16 / unfiltered 1024",
        "filter time",
    ]
    seeds = data.get("seeds") or [0]
    several = len(seeds) > 1  # eval-filter --seeds: a mean ratio over them per scene
    if several:
        columns.insert(-1, f"mean ratio, seeds {_seed_text(seeds)}")
    rows = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    spp, noise = set(), []
    for key, s in data["scenes"].items():
        f16, u1024 = s["rmse_filtered16"], s["rmse_unfiltered1024"]
        mean = f"| {s['ratio_to_unfiltered1024_mean']:.3f} " if several else ""
        rows.append(
            f"| {FILTER_SCENES.get(key, key)} | **{_num(f16)}** | {_num(s['rmse_unfiltered16'])} "
            f"| {_num(u1024)} | {_num(s.get('rmse_oidn16'))} | **{f16 / u1024:.3f}** "
            f"{mean}| {_seconds(s.get('filter_s_median'))} |"
        )
        spp.add(s.get("reference_spp"))
        if s.get("reference_noise_rmse") is not None:
            noise.append(s["reference_noise_rmse"])
    ref = "/".join(str(x) for x in sorted(x for x in spp if x)) or "?"
    res = {tuple(s["resolution"]) for s in data["scenes"].values() if s.get("resolution")}
    size = " / ".join(f"{w} x {h}" for w, h in sorted(res)) or "640 x 480"
    noise_text = f" (its own noise: {_num(min(noise), 2)}-{_num(max(noise), 2)} RMSE)" if noise else ""
    command = COMMANDS["eval_filter.json"] + (f" --seeds {_seed_text(seeds)}" if several else "")
    note = (
        f"Composite RMSE (camera units, {size}) against a {ref}-spp reference of the same tracer{noise_text}; "
        f"seed {seeds[0]}; filter time: warm median of the filter stage alone."
        f"{_machine(data)} `{command}` → `docs/eval_filter.json`."
    )
    rows += ["", note]
    return rows


def eval_table(data: dict) -> list[str]:
    """Per ground-truth scene and real-geometry mode (``results`` records): mixray against the truth."""
    rows = [
        "| scene | light | real geometry | filtered 16 vs truth | method error | missed occluders "
        "| false occluders | frame time | peer's method error | x same-input peer | x peer + OIDN |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data.get("results", []):
        mode = r["real_geometry"] + ("+planes" if r.get("extend_planes") else "")
        speedups = [r.get("speedup_vs_peer"), r.get("speedup_vs_peer_oidn")]
        rows.append(
            f"| {r['scene']} | {r.get('protocol', 'distant')} | {mode} | {_num(r['rmse_filtered16'])} "
            f"| {_num(r['method_error_rmse'])} "
            f"| {r['missed_occluders']:.1%} | {r['false_occluders']:.1%} | {_seconds(r.get('frame_s_median'))} "
            f"| {_num(r.get('peer_method_error_rmse'))} | "
            + " | ".join("-" if x is None else f"{x:.1f}" for x in speedups)
            + " |"
        )
    res = {tuple(s["resolution"]) for s in data["scenes"].values() if s.get("resolution")}
    size = ", " + " / ".join(f"{w} x {h}" for w, h in sorted(res)) if res else ""
    note = (
        f"RMSE against path-traced ground truth (environment units{size}); light: the scene's distant map, "
        "or a probe path traced at the objects' centre as a user would capture it; method error: mixray's converged "
        "answer against the truth; missed / false occluders: rays from the virtual surfaces that the true "
        "geometry blocks and mixray does not, and the reverse; same-input peer: Debevec differential rendering "
        "with Mitsuba on what mixray knows, its method error against the truth and mixray's speed-up over it "
        "(and over it + OIDN) at equal quality, each against its own converged answer."
        f"{_machine(data)} `{COMMANDS['eval.json']}` → `docs/eval.json`."
    )
    rows += ["", note]
    return rows


def bench_table(data: dict) -> list[str]:
    """One row per real-geometry mode (``by_mode``; a file without it: its top level), the
    peer's figures beside them; then the whole commands, the memory and the scaling fits."""
    w, h = data.get("resolution", ["?", "?"])
    modes = data.get("by_mode") or {data.get("real_geometry", "screen"): data}
    rows = [
        "| real geometry | frame | trace | new capture | edit | new scene set-up | culled "
        "| Mitsuba path, 16 spp | + OIDN | frame / path |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in modes.items():
        label = m.get("real_geometry", name) + ("+planes" if m.get("extend_planes") else "")
        culled = m.get("culled_fraction")
        rows.append(
            f"| {label} | {_seconds(m.get('frame_s_median'))} | {_seconds(m.get('stages_s', {}).get('trace'))} "
            f"| {_seconds(m.get('new_frame_s_median'))} | {_seconds(m.get('edit_s_median'))} "
            f"| {_seconds(m.get('cold_setup_s'))} | {'-' if culled is None else f'{culled:.1%}'} "
            f"| {_seconds(data.get('peer_path16_s'))} | {_seconds(data.get('peer_path16_oidn_s'))} "
            f"| {_num(m.get('frame_vs_peer', data.get('frame_vs_peer')), 2)} |"
        )
    extra = []
    if data.get("command_s") is not None:
        extra.append(
            f"whole `mixray render` process {_seconds(data['command_s'])} against the peer script's "
            f"{_seconds(data.get('peer_command_s'))} (ratio {_num(data.get('command_vs_peer'), 2)})"
        )
    if data.get("peak_memory_1080p_gb") is not None:
        extra.append(f"peak memory of a 1920 x 1080 frame {data['peak_memory_1080p_gb']:.2f} GiB")
    if data.get("raw_ray_test_per_s"):
        extra.append(
            f"Mitsuba on the frame's own rays: ray_test {data['raw_ray_test_per_s'] / 1e6:.0f} M/s, "
            f"ray_intersect_preliminary {(data.get('raw_ray_intersect_per_s') or 0) / 1e6:.0f} M/s"
        )
    fits = data.get("scaling_fits") or {}
    if fits:
        parts = [f"{k.removeprefix('exponent_')} {_num(v, 2)}" for k, v in fits.items() if k.startswith("exponent_")]
        extra.append("scaling exponents: " + ", ".join(parts))
    load = data.get("load_average_1min")
    load_text = f" Load average {load['start']:.1f} -> {load['end']:.1f}." if load else ""
    note = (
        f"Warm medians over {data.get('repeats', '?')} runs of the demo at {w} x {h}"
        + ("; " + "; ".join(extra) if extra else "")
        + (" (from an earlier, loaded run: `scaling_source`)" if "scaling_source" in data else "")
        + f".{_machine(data)}{load_text} `{data.get('command_line', COMMANDS['bench.json'])}` → `docs/bench.json`."
    )
    return [*rows, "", note]


def eval_seq_table(data: dict) -> list[str]:
    """Per sequence and method: RMSE and temporal error against the converged sequence."""
    rows = [
        "| sequence | method | RMSE | temporal error | RMSE vs truth |",
        "|---|---|---|---|---|",
    ]
    for name in ("synthetic", "fr1_360"):
        for method in ("spatial", "temporal", "oidn"):
            r = data.get(name, {}).get(method)
            if r:
                label = {"spatial": "filter per frame", "temporal": "**temporal + filter**", "oidn": "OIDN per frame"}
                rows.append(
                    f"| {name} | {label[method]} | {_num(r['rmse'])} | {_num(r['temporal_error'])} "
                    f"| {_num(r.get('rmse_truth'))} |"
                )
    t = data.get("synthetic", {}).get("temporal", {})
    note = (
        "Sequences at 16 spp a frame against a converged mixray sequence (the reference's own noise taken out); "
        "temporal error: RMSE of frame t less frame t-1 reprojected, less the same for the reference. "
        f"Synthetic: worst frame {_num(t.get('worst_frame_ratio'))} x per-frame filtering, "
        f"{t.get('recovery_frames', '-')} frames to recover after the object's jump, temporal stage "
        f"{_seconds(data.get('temporal_stage_s'))} of a {_seconds(data.get('frame_s_median'))} frame. "
        f"`{COMMANDS['eval_seq.json']}` → `docs/eval_seq.json`."
    )
    return [*rows, "", note]


def viewer_table(data: dict) -> list[str]:
    """The interactive session's latencies, playback rate and memory."""
    edits, rows = data.get("edits", {}), ["| measure | value |", "|---|---|"]
    server = edits.get("edit_to_preview_server", {})
    browser = data.get("browser", {}).get("edit_to_preview_browser", {})
    if server.get("count"):
        rows.append(
            f"| edit -> preview, server p50 / p95 | {_seconds(server['p50_s'])} / {_seconds(server['p95_s'])} |"
        )
    if browser.get("count"):
        rows.append(
            f"| edit -> preview drawn, Chromium p50 / p95 | {_seconds(browser['p50_s'])} / {_seconds(browser['p95_s'])} |"
        )
    if edits.get("full_over_frame") is not None:
        rows.append(
            f"| edit -> full 16-spp frame | {_seconds(edits['edit_to_full_median_s'])} "
            f"({_num(edits['full_over_frame'], 2)} x the frame) |"
        )
    if data.get("playback"):
        rows.append(f"| sequence playback, first pass | {data['playback']['first_pass_fps']:.1f} fps |")
    memory = edits.get("memory")
    if memory:
        rows.append(f"| memory over {memory['seconds']:.0f} s of scripted drags | {memory['growth']:+.1%} |")
    note = (
        f"`mixray view` on the demo at 640 x 480 (preview 160 x 120). `{COMMANDS['viewer.json']}` → `docs/viewer.json`."
    )
    return [*rows, "", note]


def results_block(docs: Path) -> str:
    """The Markdown between the markers (without them)."""
    parts = []
    for name, table in (
        ("eval_filter.json", eval_filter_table),
        ("eval.json", eval_table),
        ("bench.json", bench_table),
        ("eval_seq.json", eval_seq_table),
        ("viewer.json", viewer_table),
    ):
        data = _load(docs, name)
        if data is not None:
            parts.append("\n".join(table(data)))
    if not parts:
        parts.append("No benchmark JSON under docs/ yet (see docs/benchmarks.md).")
    note = "<!-- generated by scripts/results_table.py from docs/*.json: do not edit by hand -->"
    return "\n".join([note, "", "\n\n".join(parts), ""])


def updated_readme(text: str, block: str) -> str:
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"README has no {BEGIN} ... {END} markers")
    return text[: start + len(BEGIN)] + "\n" + block + text[end:]


def write_atomically(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.chmod(tmp, os.stat(path).st_mode & 0o777 if path.exists() else 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if README.md is out of date, write nothing")
    ap.add_argument("--readme", type=Path, default=ROOT / "README.md")
    ap.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)

    text = args.readme.read_text(encoding="utf-8")
    try:
        new = updated_readme(text, results_block(args.docs))
    except ValueError as exc:
        print(f"{args.readme}: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f"{args.readme}: results table out of date; run python3 scripts/results_table.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        write_atomically(args.readme, new)
        print(f"{args.readme}: results table rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
