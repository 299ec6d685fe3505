"""The render thread's queue and choice of work: edits tagged with ids as they are received,
and work items (apply the edits, a preview, a full frame, an accumulated frame, the next
sequence frame) chosen one at a time, so that a newer edit always comes first.

Rules: a preview follows every change, before newer edits are applied; the pending edits are
drained and applied together (a run of moves of one object as its last move); a full frame
starts once no edit has come for ``settle_s``, or at once after the preview of an isolated
edit (none came in the ``settle_s`` before it: a click, not a drag, whose next event would
interrupt it at a tile); a frame that finishes after a newer edit was received is dropped
(``stale``); a frame is published only if it is newer than the one on show (edit id, then a
new sequence frame, then full over preview, then more samples). Full and accumulated frames are traced in
tiles (``render.tracer.Tiling``); before each tile the worker asks ``urgent`` and raises
``Interrupted`` where an op or a due playback frame waits: the frame is dropped and the
waiting work runs at once (a Dr.Jit kernel cannot be cancelled, a tile is short).
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from functools import partial

import numpy as np

from ..errors import InputError

log = logging.getLogger("mixray.view")
RANK = {"preview": 0, "full": 1}


class Interrupted(Exception):
    """Raised between a frame's tiles: newer work waits, the frame is dropped."""


@dataclass
class Op:
    edit_id: int  # 0: a call on the render thread that is no edit
    apply: object  # callable run on the render thread
    future: Future | None = None
    key: object = None  # ops of one key replace each other: only the last of a run is applied


def coalesced(ops: list) -> list:
    """``ops`` without those that a later op of the same key replaces before any op without
    a key (which may change what the keys mean: an object deleted, say)."""
    kept, seen = [], set()
    for op in reversed(ops):
        if op.key is None:
            seen.clear()
        elif op.key in seen:
            continue
        else:
            seen.add(op.key)
        kept.append(op)
    return kept[::-1]


@dataclass
class WorkItem:
    kind: str  # "apply", "advance", "preview", "full", "accumulate"
    edit_id: int
    run: object  # callable run on the render thread


class Scheduler:
    """Edits in (any thread), work items out (the render thread); ``worker`` renders them:
    ``set_up()``, ``preview(edit_id)``, ``full(edit_id)``, ``accumulate(edit_id)`` (each a
    FrameRecord or None), ``accumulated()`` (frames so far, None before the full frame),
    ``advance()`` (the next sequence frame's preview)."""

    def __init__(self, worker, settle_s: float, max_frames: int, playback_fps: float):
        self.worker = worker
        self.settle_s, self.max_frames, self.playback_fps = settle_s, max_frames, playback_fps
        self.lock = threading.Condition()
        self.ops: collections.deque[Op] = collections.deque()
        self.edit_id = 0
        self.received = {"preview": {}, "full": {}}  # per quality, edit id -> when received, until a frame shows it
        self.latencies_s: collections.deque = collections.deque(maxlen=4096)  # edit received -> preview encoded
        self.full_latencies_s: collections.deque = collections.deque(maxlen=4096)  # edit received -> full frame
        self.published = None
        self.errors: collections.deque = collections.deque(maxlen=50)
        self.listeners: list = []
        self.stopped = False
        self.last_edit_t = 0.0
        self.isolated = False  # the last edit came alone: none in the settle_s before it
        self.applied = self.previewed = 0
        self.full_done: int | None = None
        self.playing = False
        self.next_tick = 0.0
        self.play_times: collections.deque = collections.deque(maxlen=64)
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self.run, name="mixray-render", daemon=True)

    # ---- any thread -----------------------------------------------------------------------

    def submit(self, apply, wait: bool = False, key=None) -> int:
        """Queue ``apply`` as a new edit (call with ``lock`` held to keep it in order with the
        state it reads; ``key``: see ``Op``); returns its id, after it ran when ``wait`` (its
        error raised here)."""
        future = Future() if wait else None
        with self.lock:
            self.edit_id += 1
            now = time.monotonic()
            self.isolated = now - self.last_edit_t >= self.settle_s
            self.received["preview"][self.edit_id] = self.received["full"][self.edit_id] = self.last_edit_t = now
            self.ops.append(Op(self.edit_id, apply, future, key))
            self.lock.notify_all()
            edit_id = self.edit_id
        if future is not None:
            future.result()
        return edit_id

    def call(self, fn):
        """Run ``fn`` on the render thread (no edit) and return its result."""
        future = Future()
        with self.lock:
            self.ops.append(Op(0, fn, future))
            self.lock.notify_all()
        return future.result()

    def stale(self, edit_id: int) -> bool:
        """Whether an edit newer than ``edit_id`` has been received."""
        with self.lock:
            return self.edit_id != edit_id or any(op.edit_id for op in self.ops)

    def urgent(self) -> bool:
        """Whether work waits that a full frame must not hold up: an op (an edit, a call), a
        due playback frame, or a stop."""
        with self.lock:
            return bool(self.ops) or self.stopped or (self.playing and time.monotonic() >= self.next_tick)

    def set_playing(self, playing: bool) -> None:
        with self.lock:
            self.playing = playing
            self.play_times.clear()
            self.lock.notify_all()

    def fps(self) -> float | None:
        times = list(self.play_times)
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 and times[-1] > times[0] else None

    def subscribe(self, notify) -> None:
        with self.lock:
            self.listeners.append(notify)

    def unsubscribe(self, notify) -> None:
        with self.lock:
            if notify in self.listeners:
                self.listeners.remove(notify)

    def wait_for(self, edit_id: int, quality: str = "preview", timeout: float = 300.0):
        """The first published frame reflecting ``edit_id`` at ``quality`` or better (scripts, tests)."""
        done = queue.Queue()

        def check(_message=None):
            rec = self.published
            if rec is not None and rec.edit_id >= edit_id and RANK[rec.quality] >= RANK[quality]:
                done.put(rec)

        self.subscribe(check)
        try:
            check()
            return done.get(timeout=timeout)
        finally:
            self.unsubscribe(check)

    def stop(self, timeout: float = 30.0) -> None:
        with self.lock:
            self.stopped = True
            self.lock.notify_all()
        if self.thread.is_alive():
            self.thread.join(timeout)

    # ---- the render thread ------------------------------------------------------------------

    def run(self) -> None:
        try:
            self.worker.set_up()
            self.publish(self.worker.preview(0))
        except Exception as exc:  # a scene that cannot render: shown in the page, the server keeps serving
            self.error(exc)
        finally:
            self.ready.set()
        while True:
            with self.lock:
                item = self.next_item()
            if item is None:
                return
            try:
                rec = item.run()
                if rec is not None and (item.kind in ("preview", "advance") or not self.stale(item.edit_id)):
                    self.publish(rec)
            except Interrupted:
                with self.lock:
                    if item.kind == "full" and self.full_done == item.edit_id:
                        self.full_done = None  # rendered again once input settles
            except Exception as exc:
                self.error(exc)

    def next_item(self) -> WorkItem | None:
        """The next piece of work (``lock`` held), waiting for one; None once stopped."""
        while not self.stopped:
            now = time.monotonic()
            if self.applied > self.previewed:  # before newer edits: a drag shows every other state at worst
                self.previewed = edit = self.applied
                return WorkItem("preview", edit, partial(self.worker.preview, edit))
            if self.ops:
                ops = list(self.ops)
                self.ops.clear()
                return WorkItem("apply", ops[-1].edit_id, partial(self.apply, ops))
            if self.playing and now >= self.next_tick:
                self.next_tick = now + 1.0 / self.playback_fps
                return WorkItem("advance", self.applied, self.advance)
            quiet = self.isolated or now - self.last_edit_t >= self.settle_s
            if not self.playing and quiet and self.full_done != self.applied:
                self.full_done = edit = self.applied
                return WorkItem("full", edit, partial(self.worker.full, edit))
            n = self.worker.accumulated()
            if not self.playing and quiet and n is not None and n < self.max_frames:
                edit = self.applied
                return WorkItem("accumulate", edit, partial(self.worker.accumulate, edit))
            wait = 1.0 if quiet else self.settle_s - (now - self.last_edit_t)
            if self.playing:
                wait = self.next_tick - now
            self.lock.wait(max(wait, 0.001))
        return None

    def apply(self, ops: list) -> None:
        for op in coalesced(ops):
            try:
                result = op.apply()
            except Exception as exc:
                if op.future is None:
                    self.error(exc)
                else:
                    op.future.set_exception(exc)
                continue
            if op.future is not None:
                op.future.set_result(result)
        edits = [op.edit_id for op in ops if op.edit_id]
        if edits:  # the replaced edits too: the state they asked for is part of the last one's
            self.applied = max(self.applied, *edits)
            self.full_done = None

    def advance(self):
        rec = self.worker.advance()
        self.play_times.append(time.monotonic())
        return rec

    def publish(self, rec) -> None:
        """Show ``rec`` if it is newer than the frame on show, and tell the listeners."""
        with self.lock:
            old = self.published
            if old is not None:
                key_old = (old.edit_id, old.frame_index == rec.frame_index, RANK[old.quality], old.spp)
                if key_old >= (rec.edit_id, True, RANK[rec.quality], rec.spp):
                    return
            self.published = rec
            target = self.latencies_s if rec.quality == "preview" else self.full_latencies_s
            waiting = self.received[rec.quality]
            for k in [k for k in waiting if k <= rec.edit_id]:
                target.append(rec.t_done - waiting.pop(k))
            if rec.quality == "full":  # a full frame shows the edits no preview showed yet, too
                for k in [k for k in self.received["preview"] if k <= rec.edit_id]:
                    self.latencies_s.append(rec.t_done - self.received["preview"].pop(k))
            listeners = list(self.listeners)
        message = {"type": "frame", **frame_info(rec), "fps": self.fps()}
        for notify in listeners:
            notify(message)

    def error(self, exc: Exception) -> None:
        text = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
        log.error("render error: %s", text, exc_info=not isinstance(exc, InputError))
        self.errors.append(text)
        for notify in list(self.listeners):
            notify({"type": "error", "message": text})


def frame_info(rec) -> dict:
    """What the page and scripts are told of a published frame."""
    h, w = rec.shape_hw
    return {
        "edit_id": rec.edit_id,
        "quality": rec.quality,
        "spp": rec.spp,
        "frame": rec.frame_index,
        "width": w,
        "height": h,
        "seed": rec.seed,
    }


def latency_stats(values) -> dict:
    """p50 / p95 / count of a list of latencies (s)."""
    v = np.asarray(list(values), float)
    if v.size == 0:
        return {"count": 0}
    return {"count": int(v.size), "p50_s": float(np.percentile(v, 50)), "p95_s": float(np.percentile(v, 95))}
