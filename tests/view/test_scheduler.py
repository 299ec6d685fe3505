"""The render thread's rules without a renderer: edits coalesce, previews come before newer
edits, a full frame waits for quiet, stale frames are dropped, and frames are published in order."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from mixray.view.scheduler import Op, Scheduler, coalesced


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
