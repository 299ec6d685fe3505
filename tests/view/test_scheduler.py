"""The render thread's rules without a renderer: edits coalesce, previews come before newer
edits, a full frame waits for quiet, stale frames are dropped, and frames are published in order."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from mixray.view.scheduler import Interrupted, Op, Scheduler, coalesced


def test_a_run_of_moves_of_one_object_keeps_its_last_up_to_a_barrier():
    ops = [Op(1, None, key="a"), Op(2, None, key="b"), Op(3, None, key="a"), Op(4, None), Op(5, None, key="a")]
    assert [op.edit_id for op in coalesced(ops)] == [2, 3, 4, 5]


@dataclass
class Rec:
    edit_id: int
    quality: str
    spp: int = 16
    frame_index: int = 0
    t_done: float = 0.0
    shape_hw: tuple = (1, 1)
    seed: int = 0


class Worker:
    """Records what the scheduler asks for; a full frame takes ``full_s``."""

    def __init__(self, full_s: float):
        self.full_s, self.calls, self.release = full_s, [], threading.Event()

    def set_up(self):
        pass

    def preview(self, edit_id):
        self.calls.append(("preview", edit_id))
        return Rec(edit_id, "preview", t_done=time.monotonic())

    def full(self, edit_id):
        self.calls.append(("full", edit_id))
        time.sleep(self.full_s)
        return Rec(edit_id, "full", t_done=time.monotonic())

    def accumulated(self):
        return None


def test_previews_follow_edits_and_a_stale_full_frame_is_dropped():
    worker = Worker(full_s=0.3)
    scheduler = Scheduler(worker, settle_s=0.05, max_frames=1, playback_fps=10.0)
    shown_frames = []
    scheduler.subscribe(lambda m: shown_frames.append((m["quality"], m["edit_id"])))
    scheduler.thread.start()
    try:
        assert scheduler.ready.wait(10)
        first = scheduler.wait_for(0, "full", timeout=10)
        assert first.quality == "full" and first.edit_id == 0
        with scheduler.lock:
            one = scheduler.submit(lambda: None)
        full_one = scheduler.wait_for(one, "preview", timeout=10)
        time.sleep(0.1)  # quiet: the full frame of edit 1 starts
        with scheduler.lock:
            two = scheduler.submit(lambda: None)  # arrives while it renders
        shown = scheduler.wait_for(two, "full", timeout=10)
        assert full_one.edit_id == one and shown.edit_id == two
        assert ("full", one) in worker.calls and ("full", one) not in shown_frames  # rendered, then dropped
        assert shown_frames[-2:] == [("preview", two), ("full", two)]
        assert scheduler.published.edit_id == two
        assert worker.calls.index(("preview", two)) > worker.calls.index(("full", one))
    finally:
        scheduler.stop()


def test_an_isolated_edit_gets_its_full_frame_at_once_a_drag_waits_for_quiet():
    """settle_s 1 s: an edit with none in the second before it has its full frame well within
    that second; of two edits 0.1 s apart, the second's full frame waits until it is 1 s old
    (the first, isolated, had one at once)."""
    worker = Worker(full_s=0.0)
    scheduler = Scheduler(worker, settle_s=1.0, max_frames=1, playback_fps=10.0)
    scheduler.thread.start()
    try:
        assert scheduler.ready.wait(10)
        scheduler.wait_for(0, "full", timeout=10)
        time.sleep(1.0)
        t0 = time.monotonic()
        with scheduler.lock:
            one = scheduler.submit(lambda: None)
        scheduler.wait_for(one, "full", timeout=10)
        assert time.monotonic() - t0 < 0.5
        time.sleep(1.0)
        with scheduler.lock:
            scheduler.submit(lambda: None)
        time.sleep(0.1)
        t1 = time.monotonic()
        with scheduler.lock:
            three = scheduler.submit(lambda: None)
        scheduler.wait_for(three, "full", timeout=10)
        assert time.monotonic() - t1 >= 0.95
        assert ("full", three - 1) in worker.calls  # the drag's first edit came alone: a tile would stop it
    finally:
        scheduler.stop()


class TiledWorker(Worker):
    """A full frame of ``tiles`` tiles, asking the scheduler before each whether to go on,
    as ``Session`` does through ``render.tracer.Tiling``."""

    def __init__(self, scheduler_box: list, tiles: int = 20, tile_s: float = 0.05):
        super().__init__(0.0)
        self.box, self.tiles, self.tile_s = scheduler_box, tiles, tile_s
        self.traced: list[tuple[int, int]] = []  # (edit id, tiles traced) per full frame begun
        self.third_tile = threading.Event()

    def full(self, edit_id):
        self.calls.append(("full", edit_id))
        self.traced.append((edit_id, 0))
        for k in range(self.tiles):
            if self.box[0].urgent():
                raise Interrupted
            if k == 2:
                self.third_tile.set()
            time.sleep(self.tile_s)
            self.traced[-1] = (edit_id, k + 1)
        return Rec(edit_id, "full", t_done=time.monotonic())


def test_an_edit_interrupts_a_tiled_full_frame_at_the_next_tile():
    """An edit received in the middle of a 1 s full frame is previewed after at most one
    0.05 s tile (not after the frame), the interrupted frame is never shown, and the edit's
    own full frame is rendered whole once input settles."""
    box: list = []
    worker = TiledWorker(box)
    scheduler = Scheduler(worker, settle_s=0.05, max_frames=1, playback_fps=10.0)
    box.append(scheduler)
    shown_frames = []
    scheduler.subscribe(lambda m: shown_frames.append((m["quality"], m["edit_id"])))
    scheduler.thread.start()
    try:
        assert scheduler.ready.wait(10)
        assert worker.third_tile.wait(10)  # the first full frame (edit 0) is under way
        t0 = time.monotonic()
        with scheduler.lock:
            one = scheduler.submit(lambda: None)
        scheduler.wait_for(one, "preview", timeout=10)
        waited = time.monotonic() - t0
        shown = scheduler.wait_for(one, "full", timeout=10)
        assert shown.edit_id == one
        begun = dict(worker.traced)
        assert 3 <= begun[0] < worker.tiles  # edit 0's frame stopped after its third tile or so
        assert begun[one] == worker.tiles
        assert ("full", 0) not in shown_frames
        assert waited < 0.5 * worker.tiles * worker.tile_s  # far less than the rest of the frame
    finally:
        scheduler.stop()


def test_play_interrupts_a_tiled_full_frame():
    """Pressing play in the middle of a full frame starts the next sequence frame at once."""
    box: list = []
    worker = TiledWorker(box)
    advanced = threading.Event()
    worker.advance = lambda: (advanced.set(), Rec(0, "preview", frame_index=1, t_done=time.monotonic()))[1]
    scheduler = Scheduler(worker, settle_s=0.05, max_frames=1, playback_fps=10.0)
    box.append(scheduler)
    scheduler.thread.start()
    try:
        assert scheduler.ready.wait(10)
        assert worker.third_tile.wait(10)
        scheduler.set_playing(True)
        assert advanced.wait(10)
        assert dict(worker.traced)[0] < worker.tiles
    finally:
        scheduler.stop()
