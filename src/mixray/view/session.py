"""One interactive session: the scene, its two renderers (full resolution, and a preview at a
fraction of it) and the edits, which the render thread (``scheduler``) turns into frames: a
preview after each change, a full filtered frame at the scene's seed once input settles,
then further seeds accumulated (``accumulate``). Edits are checked and recorded in the
object tables when received (any thread); Dr.Jit and Mitsuba calls run on the render thread.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, replace

from ..errors import InputError
from ..io.scene_file import load_scene
from ..render.environment import make_environment
from ..render.pipeline import Renderer
from ..render.resample import resize_color, resize_depth, scale_intrinsics
from ..render.tracer import Tiling
from .accumulate import Accumulator, accumulated_frame
from .document import ObjectEntry, SceneDocument, free_name, placement_fields, table_placement
from .frames import FrameRecord
from .placing import aligned_rotate, drop_on_surface, object_frame_vertices, surface_at
from .scheduler import Interrupted, Scheduler


@dataclass
class ViewSettings:
    preview_scale: int = 4  # the preview renders 1 / preview_scale of the width and height
    preview_aa: int = 2  # primary samples per pixel of the preview (times its secondary ones: 8 spp)
    preview_secondary: int = 4
    settle_s: float = 0.2  # quiet time after an edit before a full frame starts
    max_frames: int = 16  # full frames accumulated on a still scene
    playback_fps: float = 15.0  # the most frames per second a sequence plays at
    tile_s: float = 0.05  # a full frame's tiles take about this long (s): the most an edit waits for the render thread
    first_tile_rows: int = 16  # rows of a tile until a full frame has been timed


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


class Session:
    """The session's state; every public method may be called from any thread."""

    def __init__(self, scene_path: str, settings: ViewSettings | None = None):
        self.settings = settings or ViewSettings()
        self.scene = load_scene(scene_path)  # InputError before anything starts
        self.doc = SceneDocument(scene_path)
        self.uploads = tempfile.mkdtemp(prefix="mixray-view-uploads-")
        self.scheduler = Scheduler(self, self.settings.settle_s, self.settings.max_frames, self.settings.playback_fps)
        self._lock = self.scheduler.lock
        self._parsed = list(self.scene.objects)  # per entry of doc.objects, as last parsed
        self._rest: list = [None] * len(self._parsed)  # object-frame vertices, per entry
        self._acc: Accumulator | None = None
        self._acc_key: tuple | None = None  # (edit id, sequence frame) the accumulator holds
        self._exact = True  # whether the full renderer's objects are as a fresh load builds them
        seq = self.scene.sequence
        self.frame_count = len(seq.numbers) if seq else 1
        self.frame_index = self._full_frame = 0
        self.full_renderer: Renderer | None = None
        self.preview_renderer: Renderer | None = None
        self._fused = None

    @property
    def edit_id(self) -> int:
        return self.scheduler.edit_id

    @property
    def published(self) -> FrameRecord | None:
        return self.scheduler.published

    @property
    def errors(self):
        return self.scheduler.errors

    @property
    def ready(self):
        return self.scheduler.ready

    @property
    def playing(self) -> bool:
        return self.scheduler.playing

    def wait_for(self, edit_id: int, quality: str = "preview", timeout: float = 300.0) -> FrameRecord:
        return self.scheduler.wait_for(edit_id, quality, timeout)

    # ---- life cycle -------------------------------------------------------------------

    def start(self) -> None:
        self.scheduler.thread.start()

    def stop(self) -> None:
        """Stop the render thread and drop the uploads (a saved scene has its own copies)."""
        self.scheduler.stop()
        shutil.rmtree(self.uploads, ignore_errors=True)

    def set_up(self) -> None:
        """Both renderers built and their kernels compiled (a first preview and full frame)."""
        surface = None
        if self.scene.sequence is not None and self.scene.sequence.fusion is not None:
            from ..sequence.batch import fuse

            self._fused = fuse(self.scene)[0]
            surface = self._fused.surface(self.scene.capture)[0]
        self.full_renderer = Renderer(self.scene, surface=surface)
        self.full_renderer.tiling = Tiling(self.settings.first_tile_rows, self._before_tile)
        self.exposure = float(self.full_renderer.exposure)
        small = replace(preview_capture(self.scene.capture, self.settings.preview_scale), exposure=self.exposure)
        # Previews trace the march alone: a sequence frame's preview then builds no depth mesh.
        march_only = replace(self.scene.geometry, mode="screen", extend_planes=False)
        preview_scene = replace(
            self.scene, capture=small, objects=[replace(o) for o in self._parsed], geometry=march_only
        )
        self.preview_renderer = Renderer(preview_scene)
        self._rest = [object_frame_vertices(o) for o in self._parsed]
        self.surface = surface_at(self.full_renderer)

    # ---- edits (request threads) ------------------------------------------------------

    def _submit(self, apply, key=None) -> int:
        return self.scheduler.submit(apply, key=key)

    def _call(self, fn):
        return self.scheduler.call(fn)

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
            return self._submit(lambda: self._apply_move(index, placement), key=("move", index))

    def place(self, index: int, x: float, y: float, align: bool = False) -> tuple[int, dict]:
        """Move object ``index`` onto the real surface seen at (x, y) (fractions of the image's
        width and height): its lowest point along the surface normal touches the surface,
        its up axis first turned onto the normal where ``align``. Returns (edit id, the new
        translate and, where aligned, rotate)."""
        where = f"POST /api/objects/{index}/place"
        if not isinstance(align, bool):
            raise InputError(where, "align", f"expected true or false, got {align!r}")
        with self._lock:
            entry = self._entry(index, where)
            point, normal = self.surface.at(x, y, where)
            placement = table_placement(entry.table)
            change = {"rotate": aligned_rotate(placement, normal)} if align else {}
            placement = replace(placement, **{k: tuple(v) for k, v in change.items()})
            change["translate"] = drop_on_surface(self._rest[index], placement, point, normal)
            return self.move(index, change), change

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
        from ..render.virtual import MESH_FORMATS

        base = os.path.basename(name or "")
        if base != name or not base or base.startswith(".") or os.path.splitext(base)[1].lower() not in MESH_FORMATS:
            raise InputError(name, "upload", f"give a plain file name ending in one of {list(MESH_FORMATS)}")
        folder = tempfile.mkdtemp(dir=self.uploads)  # alone in a folder: a glTF can name no other upload
        try:
            path = os.path.join(folder, base)
            with open(path, "wb") as fh:
                fh.write(data)
            self._call(lambda: self._parse({"mesh": path}, len(self.doc.objects)))  # refused before it is kept
            name = free_name(self.uploads, base)  # an earlier upload of the name stays as its objects have it
            os.replace(path, os.path.join(self.uploads, name))
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        return f"upload/{name}"

    # ---- render-thread parts of the edits ----------------------------------------------

    def _parse(self, table: dict, index: int):
        obj = self.doc.parse_table(table, index)
        return obj, object_frame_vertices(obj)

    def _objects_op(self):
        """The op that gives both renderers the objects as they are now (under the lock): each
        parsed object, moved in place where its table has moved on since it was parsed."""
        snapshot = [(o, table_placement(e.table)) for o, e in zip(self._parsed, self.doc.objects)]

        def apply():
            for renderer in (self.full_renderer, self.preview_renderer):
                renderer.set_objects([replace(o) for o, _ in snapshot])
                for k, (o, placement) in enumerate(snapshot):
                    if placement != o.placement:
                        renderer.move_object(k, placement)
            self._exact = all(placement == o.placement for o, placement in snapshot)

        return apply

    def _apply_move(self, index: int, placement) -> None:
        for renderer in (self.full_renderer, self.preview_renderer):
            renderer.move_object(index, placement)
        self._exact = False

    def _apply_environment(self, matrix, exposure) -> None:
        if matrix is not None:
            env = self.full_renderer.scene.environment
            rotated = make_environment(env.radiance, matrix, 1.0, env.path)
            self.full_renderer.set_environment(rotated)
            self.preview_renderer.set_environment(rotated)
        if exposure is not None:
            self.exposure = float(exposure)
        self.full_renderer.set_exposure(self.exposure)
        self.preview_renderer.set_exposure(self.exposure)

    def _make_exact(self) -> None:
        """Objects moved in place rebuilt from their tables, as loading the saved scene builds them
        (run with no edit queued, so the tables are those the renderers show)."""
        with self._lock:
            tables = [dict(e.table) for e in self.doc.objects]
        objs = [self.doc.parse_table(t, k) for k, t in enumerate(tables)]
        self.full_renderer.set_objects(objs)
        with self._lock:
            if len(self._parsed) == len(objs):
                self._parsed = [replace(o) for o in objs]
        self._exact = True

    # ---- the render thread: the scheduler's worker ------------------------------------------

    def _before_tile(self) -> None:
        if self.scheduler.urgent():
            raise Interrupted

    def _fit_tiles(self, frame) -> None:
        """Rows per tile for the next full frames, from this one's trace time."""
        rows_s = frame.timings_s["trace"] / self.full_renderer.realmap.height
        self.full_renderer.tiling.rows = max(4, int(self.settings.tile_s / max(rows_s, 1e-9)))

    def preview(self, edit_id: int) -> FrameRecord:
        settings = self.settings
        frame = self.preview_renderer.render(
            seed=self.scene.trace.seed, aa=settings.preview_aa, secondary=settings.preview_secondary
        )
        return self._record(frame, edit_id, "preview")

    def full(self, edit_id: int) -> FrameRecord | None:
        if not self._exact:
            self._make_exact()
        self._sync_full_capture()
        frame = self.full_renderer.render(seed=self.scene.trace.seed, filtered=True)
        self._fit_tiles(frame)
        self._acc, self._acc_key = Accumulator(), (edit_id, self.frame_index)
        self._acc.add(frame.buffers)
        return self._record(frame, edit_id, "full")

    def accumulated(self) -> int | None:
        """Frames accumulated for the scene as it is now (None: its full frame is not done)."""
        current = (self.scheduler.applied, self.frame_index)
        return self._acc.n if self._acc is not None and self._acc_key == current else None

    def accumulate(self, edit_id: int) -> FrameRecord | None:
        frame = self.full_renderer.render(seed=self.scene.trace.seed + self._acc.n, filtered=False)
        self._fit_tiles(frame)
        if self.scheduler.stale(edit_id):
            return None
        self._acc.add(frame.buffers)
        image, filtered, aovs = accumulated_frame(self.full_renderer, self._acc)
        spp = self._acc.n * frame.settings["aa"] * frame.settings["secondary"]
        frame = replace(frame, composite=image, buffers=self._acc.mean(), filtered=filtered, filter_aovs=aovs)
        return self._record(frame, edit_id, "full", spp, layers=False)

    def _record(self, frame, edit_id: int, quality: str, spp: int | None = None, layers: bool = True) -> FrameRecord:
        settings = frame.settings
        rec = FrameRecord(
            edit_id,
            quality,
            spp or settings["aa"] * settings["secondary"],
            self.frame_index,
            frame.composite,
            frame.buffers,
            frame.filtered,
            frame.layers if layers else None,
            frame.filter_aovs,
            frame.exposure,
            settings["seed"],
            0.0,
            getattr(frame, "culled", None),
        )
        rec.png = rec.encode("composite", "png")
        rec.t_done = time.monotonic()
        return rec

    # ---- sequences ----------------------------------------------------------------------

    def _capture(self, i: int):
        return replace(self.scene.sequence.capture(i), exposure=self.exposure)

    def _sync_full_capture(self) -> None:
        """The full renderer on the frame on show (a sequence's fused map where it has one)."""
        if self.scene.sequence is None or self._full_frame == self.frame_index:
            return
        capture = self._capture(self.frame_index)
        surface = self._fused.surface(capture)[0] if self._fused is not None else None
        self.full_renderer.set_capture(capture, surface)
        self.surface = surface_at(self.full_renderer)
        self._full_frame = self.frame_index

    def _show_frame(self, i: int) -> FrameRecord:
        """Frame ``i`` of the sequence on show: its preview (the full renderer follows when input settles)."""
        self.frame_index = i
        self.preview_renderer.set_capture(preview_capture(self._capture(i), self.settings.preview_scale))
        self.scheduler.full_done = None
        return self.preview(self.scheduler.applied)

    def advance(self) -> FrameRecord:
        return self._show_frame((self.frame_index + 1) % self.frame_count)

    def playback(self, action: str, frame: int | None = None) -> None:
        """play / pause / step / seek (``frame``) of a [sequence] scene."""
        if self.scene.sequence is None:
            raise InputError("POST /api/playback", "action", "the scene has no [sequence]")
        if action in ("play", "pause"):
            self.scheduler.set_playing(action == "play")
            return
        if action == "step":
            frame = (self.frame_index + 1) % self.frame_count
        elif action != "seek":
            raise InputError("POST /api/playback", "action", f"expected play, pause, step or seek, got {action!r}")
        if isinstance(frame, bool) or not isinstance(frame, int) or not 0 <= frame < self.frame_count:
            raise InputError("POST /api/playback", "frame", f"expected 0..{self.frame_count - 1}, got {frame!r}")
        self._call(lambda: self.scheduler.publish(self._show_frame(frame)))
