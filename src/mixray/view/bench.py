"""The viewer's benchmark (``mixray bench --viewer``): edit -> preview latency at the server
(edit received -> preview PNG encoded) and in a browser (edit sent -> frame drawn), edit ->
full 16-spp frame against the warm full-frame time, first-pass playback rate of a sequence,
and memory over a scripted run of edits."""

from __future__ import annotations

import shutil
import statistics
import threading
import time

import numpy as np

from .scheduler import latency_stats
from .session import Session, ViewSettings


def rss_bytes() -> int:
    """This process's resident set size (Linux /proc)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def drag_path(n: int, y: float = 0.6) -> list[tuple[float, float]]:
    """``n`` cursor positions (image fractions) back and forth across the lower middle of the image."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return [(0.5 + 0.2 * float(np.sin(a)), y) for a in t]


def scripted_drag(session: Session, steps: int, interval_s: float) -> None:
    """Drag object 0 along ``drag_path`` at one cursor position per ``interval_s``, then wait for its full frame."""
    for x, y in drag_path(steps):
        session.place(0, x, y)
        time.sleep(interval_s)
    session.wait_for(session.edit_id, "full")


def frame_s_median(session: Session, repeats: int = 3) -> float:
    """Warm median wall time (s) of one full filtered frame of the session's scene as ``mixray
    render`` traces it (in one piece, not in the session's interruptible tiles; render thread idle)."""
    renderer = session.full_renderer

    def untiled():
        tiling, renderer.tiling = renderer.tiling, None
        try:
            renderer.render(seed=session.scene.trace.seed)
        finally:
            renderer.tiling = tiling

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        session._call(untiled)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


EDITS = 8  # isolated edits timed to their full frame, enough that one slow frame does not move the median
EDIT_PAUSE_S = 0.3  # quiet after each, so that none queues behind the one before


def bench_edits(scene_path: str, steps: int = 40, interval_s: float = 0.1, memory_s: float = 60.0) -> dict:
    """Latencies of a scripted drag on ``scene_path`` and memory over ``memory_s`` of such drags."""
    session = Session(scene_path, ViewSettings(max_frames=1))
    session.start()
    session.ready.wait()
    session.wait_for(0, "full")
    scripted_drag(session, 8, interval_s)  # warms the kernels of the moved geometry
    session.scheduler.latencies_s.clear()
    session.scheduler.full_latencies_s.clear()
    scripted_drag(session, steps, interval_s)
    preview = latency_stats(session.scheduler.latencies_s)
    full_times = []
    for x, y in drag_path(EDITS):  # one edit, then quiet: edit received -> its first full frame
        t0 = time.monotonic()
        session.place(0, x, y)
        session.wait_for(session.edit_id, "full")
        full_times.append(time.monotonic() - t0)
        time.sleep(EDIT_PAUSE_S)
    frame_s = frame_s_median(session)
    rss0, t_end, runs = rss_bytes(), time.monotonic() + memory_s, 0
    while time.monotonic() < t_end:
        scripted_drag(session, 10, interval_s)
        runs += 1
    rss1 = rss_bytes()
    session.stop()
    return {
        "scene": scene_path,
        "resolution": list(session.scene.capture.shape[::-1]),
        "preview_resolution": list(session.preview_renderer.scene.capture.shape[::-1]),
        "edit_to_preview_server": preview,
        "edit_to_full_s": full_times,
        "edit_to_full_median_s": statistics.median(full_times),
        "frame_s_median": frame_s,
        "full_over_frame": statistics.median(full_times) / frame_s,
        "memory": {
            "seconds": memory_s,
            "drags": runs,
            "rss_start_mb": rss0 / 2**20,
            "rss_end_mb": rss1 / 2**20,
            "growth": rss1 / rss0 - 1.0,
        },
    }


def bench_playback(scene_path: str) -> dict:
    """Frames per second of the first pass through a [sequence] scene (no frame cache, preview quality)."""
    session = Session(scene_path)
    session.start()
    session.ready.wait()
    session.wait_for(0, "preview")
    n = session.frame_count
    t0 = time.monotonic()
    session.playback("play")
    while len(session.scheduler.play_times) < n:
        time.sleep(0.01)
    elapsed = time.monotonic() - t0
    session.playback("pause")
    session.stop()
    return {"scene": scene_path, "frames": n, "first_pass_fps": n / elapsed}


def bench_browser(scene_path: str, steps: int = 30, port: int = 8766, screenshot: str | None = None) -> dict:
    """Edit sent -> frame drawn, as the page measures it, over a drag in headless Chromium."""
    import uvicorn
    from playwright.sync_api import sync_playwright

    from .app import ViewConfig, create_app

    session = Session(scene_path, ViewSettings(max_frames=1))
    config = ViewConfig(port=port)
    app = create_app(session, config)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        while not server.started:
            time.sleep(0.05)
        session.ready.wait()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1000, "height": 760})
            page.goto(f"http://127.0.0.1:{port}/?token={config.token}")
            page.wait_for_function("document.getElementById('status').textContent.includes('full')", timeout=120000)
            box = page.locator("#frame").bounding_box()
            oid = session.published.filtered.object_id
            rows, cols = np.nonzero(oid == 1)
            h, w = oid.shape
            x0 = box["x"] + (cols.mean() + 0.5) / w * box["width"]
            y0 = box["y"] + (rows.mean() + 0.5) / h * box["height"]
            page.mouse.move(x0, y0)
            page.mouse.down()
            for fx, _ in drag_path(steps):
                page.mouse.move(box["x"] + fx * box["width"], y0)
                time.sleep(0.1)
            page.mouse.up()
            last = session.edit_id
            page.wait_for_function(  # the edit's full frame on screen
                f"(() => {{ const t = document.getElementById('status').textContent;"
                f" return t.includes('full') && Number(t.split(' ')[1]) >= {last}; }})()",
                timeout=120000,
            )
            page.wait_for_timeout(2500)  # the page reports its latencies every 2 s
            if screenshot:
                page.screenshot(path=screenshot)
            stats = page.evaluate("fetch('/api/stats').then(r => r.json())")
            browser.close()
        return {"scene": scene_path, "edit_to_preview_browser": stats["browser_preview"], "server": stats["preview"]}
    finally:
        server.should_exit = True
        thread.join(30)
        session.stop()


def viewer_bench(scene_path: str, sequence_path: str | None, memory_s: float = 60.0, browser: bool = True) -> dict:
    """Everything above, as ``mixray bench --viewer --json`` reports it."""
    scene_path = str(scene_path)
    out = {"edits": bench_edits(scene_path, memory_s=memory_s)}
    if sequence_path:
        out["playback"] = bench_playback(sequence_path)
    if browser and shutil.which("chromium"):
        out["browser"] = bench_browser(scene_path)
    return out
