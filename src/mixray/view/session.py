"""One interactive session: the scene, its two renderers (full resolution, and a preview at a
fraction of it), the edits and a single render thread that turns them into frames.

Every edit gets an id when it is received. The render thread drains the edits, applies them
to both renderers, renders a preview, and once no edit has come for ``settle_s`` a full
filtered frame at the scene's seed, then further seeds accumulated (``accumulate``). A full
frame that finishes after a newer edit came in is dropped; a frame is published only if it
is newer (edit id, then quality and samples) than the one on show. Work is a queue of items
tagged with their edit id, so tiles (when the renderer traces pixel subsets) can be items too.
Dr.Jit and Mitsuba calls run on the render thread only.
"""

from __future__ import annotations

import collections
import logging
import queue
import tempfile
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..io.scene_file import load_scene
from ..render.environment import make_environment
from ..render.pipeline import Renderer
from ..render.resample import resize_color, resize_depth, scale_intrinsics
from .accumulate import Accumulator, accumulated_frame
from .document import ObjectEntry, SceneDocument, placement_fields, table_placement
from .frames import FrameRecord
from .placing import drop_on_surface, object_frame_vertices, surface_at

log = logging.getLogger("mixray.view")


@dataclass
class ViewSettings:
    preview_scale: int = 4  # the preview renders 1 / preview_scale of the width and height
    settle_s: float = 0.2  # quiet time after an edit before a full frame starts
    max_frames: int = 16  # full frames accumulated on a still scene
    playback_fps: float = 15.0  # the most frames per second a sequence plays at


def preview_capture(capture, scale: int):
    """The capture at 1 / ``scale`` of its size: colour by area averaging, depth by the nearest
    pixel centre, intrinsics with pixel centres at integers (``render.resample``)."""
    h, w = capture.shape
    width, height = max(1, w // scale), max(1, h // scale)
    return replace(
        capture,
        color=resize_color(capture.color, width, height),
        depth_m=resize_depth(capture.depth_m, width, height),
        intrinsics=scale_intrinsics(capture.intrinsics, width / w, height / h),
    )


@dataclass
class _Op:
    edit_id: int
    apply: object  # callable run on the render thread
    future: Future | None = None


class Session:
    """The session's state; every public method may be called from any thread."""

    def __init__(self, scene_path: str, settings: ViewSettings | None = None):
        self.settings = settings or ViewSettings()
        self.scene = load_scene(scene_path)  # InputError before anything starts
        self.doc = SceneDocument(scene_path)
        self.uploads = tempfile.mkdtemp(prefix="mixray-view-uploads-")
        self._lock = threading.Condition()
        self._ops: collections.deque[_Op] = collections.deque()
        self._parsed = list(self.scene.objects)  # per entry of doc.objects, as last parsed
        self._rest: list = [None] * len(self._parsed)  # object-frame vertices, per entry
        self.edit_id = 0
        self._received: dict[int, float] = {}
        self.latencies_s: collections.deque = collections.deque(maxlen=4096)  # edit received -> preview encoded
        self.full_latencies_s: collections.deque = collections.deque(maxlen=4096)  # edit received -> full frame
        self.published: FrameRecord | None = None
        self.errors: collections.deque = collections.deque(maxlen=50)
        self._listeners: list = []
        self._stopped = False
        self._last_edit_t = 0.0
        self._applied = self._previewed = 0
        self._full_done: int | None = None
        self._acc: Accumulator | None = None
        self._exact = True  # whether the full renderer's objects are as a fresh load builds them
        seq = self.scene.sequence
        self.frame_count = len(seq.numbers) if seq else 1
        self.frame_index = 0
        self.playing = False
        self._next_tick = 0.0
        self.play_times: collections.deque = collections.deque(maxlen=64)
        self.full: Renderer | None = None
        self.preview: Renderer | None = None
        self._fused = None
        self.ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mixray-render", daemon=True)

    # ---- life cycle -------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 30.0) -> None:
        with self._lock:
            self._stopped = True
            self._lock.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _set_up(self) -> None:
        """Both renderers built and their kernels compiled (a first preview and full frame)."""
        surface = None
        if self.scene.sequence is not None and self.scene.sequence.fusion is not None:
            from ..sequence.batch import fuse

            self._fused = fuse(self.scene)[0]
            surface = self._fused.surface(self.scene.capture)[0]
        self.full = Renderer(self.scene, surface=surface)
        self.exposure = float(self.full.exposure)
        small = replace(preview_capture(self.scene.capture, self.settings.preview_scale), exposure=self.exposure)
        self.preview = Renderer(replace(self.scene, capture=small, objects=[replace(o) for o in self._parsed]))
        self._rest = [object_frame_vertices(o) for o in self._parsed]
        self.surface = surface_at(self.full)

    # ---- edits (request threads) ------------------------------------------------------

    def _submit(self, apply, wait: bool = False) -> int:
        """Queue ``apply`` (run on the render thread) as a new edit; returns its id, after it
        ran when ``wait`` (its InputError raised here)."""
        future = Future() if wait else None
        with self._lock:
            self.edit_id += 1
            edit_id = self.edit_id
            self._received[edit_id] = time.monotonic()
            self._last_edit_t = time.monotonic()
            self._ops.append(_Op(edit_id, apply, future))
            self._lock.notify_all()
        if future is not None:
            future.result()
        return edit_id

    def _call(self, fn):
        """Run ``fn`` on the render thread (no edit) and return its result."""
        future = Future()
        with self._lock:
            self._ops.append(_Op(0, fn, future))
            self._lock.notify_all()
        return future.result()

    def _entry(self, index: int, where: str) -> ObjectEntry:
        if not isinstance(index, int) or not 0 <= index < len(self.doc.objects):
            raise InputError(where, "index", f"no object {index}; the scene has {len(self.doc.objects)}")
        return self.doc.objects[index]

    def move(self, index: int, body: dict) -> int:
        """PATCH /api/objects/{i} with any of translate / rotate / scale (absolute, as in the TOML)."""
        where = f"PATCH /api/objects/{index}"
        with self._lock:
            entry = self._entry(index, where)
            values = placement_fields(body, where)
            entry.table.update(values)
            entry.edited |= set(values)
            placement = table_placement(entry.table)
            return self._submit(lambda: self._apply_move(index, placement))

    def place(self, index: int, x: float, y: float) -> tuple[int, list]:
        """Move object ``index`` onto the real surface seen at (x, y) (fractions of the image's
        width and height): its lowest point along the surface normal touches the surface."""
        where = f"POST /api/objects/{index}/place"
        with self._lock:
            entry = self._entry(index, where)
            rest = self._rest[index]
            point, normal = self.surface.at(x, y, where)
            translate = drop_on_surface(rest, table_placement(entry.table), point, normal)
        self.move(index, {"translate": translate})
        return self.edit_id, translate

    def set_material(self, index: int, body) -> int:
        where = f"PATCH /api/objects/{index}"
        with self._lock:
            entry = self._entry(index, where)
            table = {**entry.table, "material": self.doc.material_table(body, where)}
        obj, rest = self._call(lambda: self._parse(table, index))
        with self._lock:
            if index >= len(self.doc.objects) or self.doc.objects[index] is not entry:
                raise InputError(where, "index", "the object was deleted meanwhile")
            entry.table = {**entry.table, "material": table["material"]}
            entry.edited.add("material")
            self._parsed[index], self._rest[index] = obj, rest
            return self._submit(self._objects_op())

    def add(self, body: dict) -> tuple[int, int]:
        """POST /api/objects: a mesh of the scene's folder or an upload, placed and materialised
        as a scene file's [[object]] table is; returns (edit id, the new object's index)."""
        where = "POST /api/objects"
        if not isinstance(body, dict):
            raise InputError(where, "body", "expected a JSON object")
        allowed = {"mesh", "translate", "rotate", "scale", "material", "name"}
        unknown = sorted(set(body) - allowed)
        if unknown:
            raise InputError(where, unknown[0], f"unknown key; allowed: {sorted(allowed)}")
        mesh, upload_name = self.doc.resolve_mesh(body.get("mesh"), self.uploads)
        table = {"mesh": mesh, **placement_fields(body, where)}
        if "material" in body:
            table["material"] = self.doc.material_table(body["material"], where)
        if "name" in body:
            table["name"] = str(body["name"])
        obj, rest = self._call(lambda: self._parse(table, len(self.doc.objects)))
        with self._lock:
            self.doc.objects.append(ObjectEntry(table, None, upload_name))
            self._parsed.append(obj)
            self._rest.append(rest)
            return self._submit(self._objects_op()), len(self.doc.objects) - 1

    def delete(self, index: int) -> int:
        with self._lock:
            self._entry(index, f"DELETE /api/objects/{index}")
            del self.doc.objects[index], self._parsed[index], self._rest[index]
            return self._submit(self._objects_op())

    def set_environment(self, body: dict) -> int:
        """PATCH /api/environment: ``rotation`` or ``yaw`` (as the scene orients its map) and / or ``exposure``."""
        where = "PATCH /api/environment"
        if not isinstance(body, dict):
            raise InputError(where, "body", "expected a JSON object")
        exposure = body.get("exposure")
        if exposure is not None and (
            isinstance(exposure, bool) or not isinstance(exposure, (int, float)) or not 0 < exposure < float("inf")
        ):
            raise InputError(where, "exposure", f"expected a positive number, got {exposure!r}")
        with self._lock:
            self.doc.set_environment(body)
            rotate = "rotation" in body or "yaw" in body
            matrix = self.doc.env_matrix()
            return self._submit(lambda: self._apply_environment(matrix if rotate else None, exposure))

    def upload(self, name: str, data: bytes) -> str:
        """Keep an uploaded mesh if the scene files' validation accepts it; returns its ``upload/NAME``."""
        import os

        from ..render.virtual import MESH_FORMATS

        base = os.path.basename(name or "")
        if base != name or not base or base.startswith(".") or os.path.splitext(base)[1].lower() not in MESH_FORMATS:
            raise InputError(name, "upload", f"give a plain file name ending in one of {list(MESH_FORMATS)}")
        folder = tempfile.mkdtemp(dir=self.uploads)
        path = os.path.join(folder, base)
        with open(path, "wb") as fh:
            fh.write(data)
        self._call(lambda: self._parse({"mesh": path}, len(self.doc.objects)))  # refused before it is kept
        final = os.path.join(self.uploads, base)
        os.replace(path, final)
        return f"upload/{base}"

    # ---- render-thread parts of the edits ----------------------------------------------

    def _parse(self, table: dict, index: int):
        obj = self.doc.parse_table(table, index)
        return obj, object_frame_vertices(obj)

    def _objects_op(self):
        """The op that gives both renderers the objects as they are now (under the lock): each
        parsed object, moved in place where its table has moved on since it was parsed."""
        snapshot = [(o, table_placement(e.table)) for o, e in zip(self._parsed, self.doc.objects)]

        def apply():
            for renderer in (self.full, self.preview):
                renderer.set_objects([replace(o) for o, _ in snapshot])
                for k, (o, placement) in enumerate(snapshot):
                    if placement != o.placement:
                        renderer.move_object(k, placement)
            self._exact = all(placement == o.placement for o, placement in snapshot)

        return apply

    def _apply_move(self, index: int, placement) -> None:
        for renderer in (self.full, self.preview):
            renderer.move_object(index, placement)
        self._exact = False

    def _apply_environment(self, matrix, exposure) -> None:
        if matrix is not None:
            env = self.full.scene.environment
            rotated = make_environment(env.radiance, matrix, 1.0, env.path)
            self.full.set_environment(rotated)
            self.preview.set_environment(rotated)
        if exposure is not None:
            self.exposure = float(exposure)
        self.full.set_exposure(self.exposure)
        self.preview.set_exposure(self.exposure)

    def _make_exact(self) -> None:
        """Objects moved in place rebuilt from their tables, as loading the saved scene builds them
        (run with no edit queued, so the tables are those the renderers show)."""
        with self._lock:
            tables = [dict(e.table) for e in self.doc.objects]
        objs = [self.doc.parse_table(t, k) for k, t in enumerate(tables)]
        self.full.set_objects(objs)
        with self._lock:
            if len(self._parsed) == len(objs):
                self._parsed = [replace(o) for o in objs]
        self._exact = True

    # ---- the render thread ------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._set_up()
            self._publish(self._render_preview(0), 0)
        except Exception as exc:  # a scene that cannot render: shown in the page, the server keeps serving
            self._error(exc)
        finally:
            self.ready.set()
        while True:
            with self._lock:
                item = self._next_item()
                if item is None:
                    return
            try:
                item()
            except Exception as exc:
                self._error(exc)

    def _next_item(self):
        """The next piece of work (under the lock), waiting for one; None once stopped."""
        while not self._stopped:
            now = time.monotonic()
            if self._ops:
                ops = list(self._ops)
                self._ops.clear()
                return lambda: self._apply_ops(ops)
            if self.full is None:
                self._lock.wait(1.0)
                continue
            if self.playing and now >= self._next_tick:
                return self._advance
            if self._applied > self._previewed:
                edit = self._applied
                return lambda: self._publish(self._render_preview(edit), edit)
            quiet = now - self._last_edit_t >= self.settings.settle_s
            if not self.playing and quiet and self._full_done != self._applied:
                edit = self._applied
                return lambda: self._render_full(edit)
            if not self.playing and self._acc is not None and self._acc.n < self.settings.max_frames:
                edit = self._applied
                return lambda: self._accumulate(edit)
            wait = self.settings.settle_s - (now - self._last_edit_t) if not quiet else 1.0
            if self.playing:
                wait = max(self._next_tick - now, 0.001)
            self._lock.wait(max(wait, 0.001))
        return None

    def _apply_ops(self, ops: list) -> None:
        for op in ops:
            try:
                result = op.apply()
            except Exception as exc:
                if op.future is None:
                    self._error(exc)
                else:
                    op.future.set_exception(exc)
                continue
            if op.future is not None:
                op.future.set_result(result)
            if op.edit_id:
                self._applied = max(self._applied, op.edit_id)
                self._acc, self._full_done = None, None

    def _render_preview(self, edit_id: int) -> FrameRecord:
        self._previewed = edit_id
        frame = self.preview.render(seed=self.scene.trace.seed)
        return self._record(frame, edit_id, "preview")

    def _record(self, frame, edit_id: int, quality: str, spp: int | None = None) -> FrameRecord:
        settings = frame.settings
        rec = FrameRecord(
            edit_id,
            quality,
            spp or settings["aa"] * settings["secondary"],
            self.frame_index,
            frame.composite,
            frame.buffers,
            frame.filtered,
            frame.layers,
            frame.filter_aovs,
            frame.exposure,
            settings["seed"],
            0.0,
        )
        rec.png = rec.encode("composite", "png")
        rec.t_done = time.monotonic()
        return rec

    def _stale(self, edit_id: int) -> bool:
        with self._lock:
            return bool(self._ops) or self.edit_id != edit_id

    def _render_full(self, edit_id: int) -> None:
        if not self._exact:
            self._make_exact()
        self._sync_full_capture()
        frame = self.full.render(seed=self.scene.trace.seed, filtered=True)
        self._full_done = edit_id
        if self._stale(edit_id):
            return  # a newer edit came in while it rendered: dropped
        self._acc = Accumulator()
        self._acc.add(frame.buffers)
        self._publish(self._record(frame, edit_id, "full"), edit_id)

    def _accumulate(self, edit_id: int) -> None:
        frame = self.full.render(seed=self.scene.trace.seed + self._acc.n, filtered=False)
        if self._stale(edit_id) or self._acc is None:
            return
        self._acc.add(frame.buffers)
        image, filtered, aovs = accumulated_frame(self.full, self._acc)
        spp = self._acc.n * frame.settings["aa"] * frame.settings["secondary"]
        frame = replace(frame, composite=image, buffers=self._acc.mean(), filtered=filtered, filter_aovs=aovs)
        rec = self._record(frame, edit_id, "full", spp)
        rec.layers = None
        self._publish(rec, edit_id)

    def _publish(self, rec: FrameRecord, edit_id: int) -> None:
        rank = {"preview": 0, "full": 1}
        with self._lock:
            old = self.published
            if old is not None and (old.edit_id, old.frame_index == rec.frame_index, rank[old.quality], old.spp) >= (
                rec.edit_id,
                True,
                rank[rec.quality],
                rec.spp,
            ):
                return
            self.published = rec
            done = rec.t_done
            target = self.latencies_s if rec.quality == "preview" else self.full_latencies_s
            for k in [k for k in self._received if k <= edit_id]:
                target.append(done - self._received[k])
                if rec.quality == "full":
                    del self._received[k]
            listeners = list(self._listeners)
        message = {"type": "frame", **self.frame_info(rec)}
        for notify in listeners:
            notify(message)

    def _error(self, exc: Exception) -> None:
        text = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
        log.error("render error: %s", text, exc_info=not isinstance(exc, InputError))
        self.errors.append(text)
        for notify in list(self._listeners):
            notify({"type": "error", "message": text})

    # ---- sequences ----------------------------------------------------------------------

    def _capture(self, i: int):
        return replace(self.scene.sequence.capture(i), exposure=self.exposure)

    def _sync_full_capture(self) -> None:
        """The full renderer on the frame on show (a sequence's fused map where it has one)."""
        if self.scene.sequence is None or getattr(self, "_full_frame", 0) == self.frame_index:
            return
        capture = self._capture(self.frame_index)
        surface = self._fused.surface(capture)[0] if self._fused is not None else None
        self.full.set_capture(capture, surface)
        self.surface = surface_at(self.full)
        self._full_frame = self.frame_index

    def _show_frame(self, i: int) -> None:
        self.frame_index = i
        self.preview.set_capture(preview_capture(self._capture(i), self.settings.preview_scale))
        self._acc, self._full_done = None, None
        self._publish(self._render_preview(self._applied), self._applied)

    def _advance(self) -> None:
        self._next_tick = time.monotonic() + 1.0 / self.settings.playback_fps
        self._show_frame((self.frame_index + 1) % self.frame_count)
        self.play_times.append(time.monotonic())

    def playback(self, action: str, frame: int | None = None) -> None:
        """play / pause / step / seek (``frame``) of a [sequence] scene."""
        if self.scene.sequence is None:
            raise InputError("POST /api/playback", "action", "the scene has no [sequence]")
        if action in ("play", "pause"):
            with self._lock:
                self.playing = action == "play"
                self.play_times.clear()
                self._lock.notify_all()
            return
        if action == "step":
            frame = (self.frame_index + 1) % self.frame_count
        if not isinstance(frame, int) or not 0 <= frame < self.frame_count:
            raise InputError("POST /api/playback", "frame", f"expected 0..{self.frame_count - 1}, got {frame!r}")
        self._call(lambda: self._show_frame(frame))

    def fps(self) -> float | None:
        times = list(self.play_times)
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 and times[-1] > times[0] else None

    # ---- reading ----------------------------------------------------------------------------

    def frame_info(self, rec: FrameRecord) -> dict:
        h, w = rec.shape_hw
        return {
            "edit_id": rec.edit_id,
            "quality": rec.quality,
            "spp": rec.spp,
            "frame": rec.frame_index,
            "width": w,
            "height": h,
            "seed": rec.seed,
            "fps": self.fps(),
        }

    def subscribe(self, notify) -> None:
        with self._lock:
            self._listeners.append(notify)

    def unsubscribe(self, notify) -> None:
        with self._lock:
            if notify in self._listeners:
                self._listeners.remove(notify)

    def wait_for(self, edit_id: int, quality: str = "preview", timeout: float = 120.0) -> FrameRecord:
        """The first published frame reflecting ``edit_id`` at ``quality`` or better (scripts, tests)."""
        done = queue.Queue()
        rank = {"preview": 0, "full": 1}

        def check(_msg=None):
            rec = self.published
            if rec is not None and rec.edit_id >= edit_id and rank[rec.quality] >= rank[quality]:
                done.put(rec)

        self.subscribe(check)
        try:
            check()
            return done.get(timeout=timeout)
        finally:
            self.unsubscribe(check)


def latency_stats(values) -> dict:
    """p50 / p95 / count of a list of latencies (s)."""
    v = np.asarray(list(values), float)
    if v.size == 0:
        return {"count": 0}
    return {"count": int(v.size), "p50_s": float(np.percentile(v, 50)), "p95_s": float(np.percentile(v, 95))}
