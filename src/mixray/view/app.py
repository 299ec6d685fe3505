"""The ``mixray view`` web app (Starlette): the page, its assets, and the HTTP/JSON API the page
and scripts drive (docs/view.md).

Every request must come to an allowed Host (127.0.0.1 / localhost / [::1] or the --host,
at the session's port: a DNS-rebinding page's host is refused), from no Origin or the
page's own, and carry the session's token (``?token=`` once, then the cookie the page
sets, or the ``X-Mixray-Token`` header), so another page in the user's browser can neither
read frames nor drive edits. Only the package's own assets and this session's exports are
served, by name from fixed lists.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import secrets
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie
from importlib import resources
from urllib.parse import parse_qs

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from ..errors import InputError
from .document import default_save_name
from .frames import VIEWS
from .scheduler import frame_info, latency_stats
from .session import Session

TOKEN_COOKIE = "mixray_token"
TOKEN_HEADER = "x-mixray-token"
STATIC = resources.files("mixray.view") / "static"
STATIC_FILES = {"index.html": "text/html", "app.js": "text/javascript", "style.css": "text/css"}


@dataclass
class ViewConfig:
    """The server's address and limits: ``hosts`` the host names it answers to (with ``port``),
    ``token`` the session's secret, ``out_dir`` where Export writes."""

    port: int = 8000
    hosts: tuple = ("127.0.0.1", "localhost", "[::1]")
    token: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    out_dir: str = "out/view"
    upload_limit_bytes: int = 64 << 20

    def allowed_hosts(self) -> set[str]:
        return {f"{h}:{self.port}" for h in self.hosts}


class Guard:
    """ASGI middleware: Host, Origin and token checks on every HTTP request and WebSocket."""

    def __init__(self, app, config: ViewConfig):
        self.app, self.config = app, config

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        reason = self.refusal(scope, headers)
        if reason is None:
            return await self.app(scope, receive, send)
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
            return
        await PlainTextResponse(f"forbidden: {reason}", status_code=403)(scope, receive, send)

    def refusal(self, scope, headers: dict) -> str | None:
        allowed = self.config.allowed_hosts()
        if headers.get("host") not in allowed:
            return "unknown Host (open the URL that mixray view printed)"
        origin = headers.get("origin")
        if origin is not None and origin not in {f"http://{h}" for h in allowed}:
            return "cross-origin request"
        if scope["type"] == "websocket" and origin is None:
            return "WebSocket without an Origin"
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        cookie = SimpleCookie()
        try:
            cookie.load(headers.get("cookie", ""))
        except CookieError:
            return "malformed Cookie header"
        offered = [
            *query.get("token", []),
            headers.get(TOKEN_HEADER, ""),
            cookie[TOKEN_COOKIE].value if TOKEN_COOKIE in cookie else "",
        ]
        if not any(secrets.compare_digest(t.encode(), self.config.token.encode()) for t in offered if t):
            return "missing or wrong token (open the URL that mixray view printed)"
        return None


def _error(exc: Exception) -> JSONResponse:
    if isinstance(exc, InputError):
        return JSONResponse({"error": str(exc)}, status_code=400)
    return JSONResponse({"error": f"{type(exc).__name__}: {exc}"}, status_code=500)


async def _json(request: Request) -> dict:
    try:
        body = await request.json()
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{request.method} {request.url.path}", "body", f"not JSON: {exc}") from exc
    if not isinstance(body, dict):
        raise InputError(f"{request.method} {request.url.path}", "body", "expected a JSON object")
    return body


def create_app(session: Session, config: ViewConfig) -> Starlette:
    """The app of one session (``session`` started or not; the lifespan starts and stops it)."""
    exports: dict[str, str] = {}
    browser_latencies: list[float] = []

    def api(handler):
        async def endpoint(request: Request):
            try:
                return await handler(request)
            except Exception as exc:  # the page shows the message; the server keeps serving
                return _error(exc)

        return endpoint

    async def index(request: Request):
        response = FileResponse(str(STATIC / "index.html"), media_type="text/html")
        response.set_cookie(TOKEN_COOKIE, config.token, httponly=True, samesite="strict")
        response.headers["Cache-Control"] = "no-store"
        return response

    async def static(request: Request):
        name = request.path_params["name"]
        if name not in STATIC_FILES:
            return PlainTextResponse("not found", status_code=404)
        return FileResponse(str(STATIC / name), media_type=STATIC_FILES[name])

    async def output(request: Request):
        name = request.path_params["name"]
        if name not in exports:
            return PlainTextResponse("not found", status_code=404)
        return FileResponse(exports[name])

    def scene_json() -> dict:
        doc = session.doc
        with session._lock:
            objects = [{"index": k, **e.table} for k, e in enumerate(doc.objects)]
            info = frame_info(session.published) if session.published else None
        return {
            "path": doc.path,
            "objects": objects,
            "environment": {
                "keys": doc.env_keys,
                "rotation": doc.rotation,
                "up": doc.up,
                "yaw": doc.yaw,
                "exposure": getattr(session, "exposure", None),
            },
            "sequence": {"frames": session.frame_count, "frame": session.frame_index, "playing": session.playing}
            if session.scene.sequence
            else None,
            "frame": info,
            "views": list(VIEWS),
            "edit_id": session.edit_id,
            "ready": session.ready.is_set(),
            "errors": list(session.errors),
            "default_save_name": default_save_name(doc.path),
        }

    @api
    async def get_scene(request: Request):
        return JSONResponse(scene_json())

    @api
    async def patch_object(request: Request):
        index = int(request.path_params["index"])
        body = await _json(request)
        edit = None
        placement = {k: body[k] for k in ("translate", "rotate", "scale") if k in body}
        unknown = sorted(set(body) - {"translate", "rotate", "scale", "material"})
        if unknown:
            raise InputError(f"PATCH /api/objects/{index}", unknown[0], "unknown key")
        if "material" in body:
            edit = await run_in_threadpool(session.set_material, index, body["material"])
        if placement:
            edit = await run_in_threadpool(session.move, index, placement)
        if edit is None:
            raise InputError(f"PATCH /api/objects/{index}", "body", "nothing to change")
        return JSONResponse({"edit_id": edit})

    @api
    async def place_object(request: Request):
        index = int(request.path_params["index"])
        body = await _json(request)
        edit, change = await run_in_threadpool(
            session.place, index, body.get("x"), body.get("y"), body.get("align", False)
        )
        return JSONResponse({"edit_id": edit, **change})

    @api
    async def add_object(request: Request):
        edit, index = await run_in_threadpool(session.add, await _json(request))
        return JSONResponse({"edit_id": edit, "index": index})

    @api
    async def delete_object(request: Request):
        edit = await run_in_threadpool(session.delete, int(request.path_params["index"]))
        return JSONResponse({"edit_id": edit})

    @api
    async def patch_environment(request: Request):
        edit = await run_in_threadpool(session.set_environment, await _json(request))
        return JSONResponse({"edit_id": edit})

    @api
    async def frame(request: Request):
        fmt = request.path_params["fmt"]
        if fmt not in ("png", "exr"):
            return PlainTextResponse("not found", status_code=404)
        view = request.query_params.get("view", "composite")
        if view not in VIEWS:
            raise InputError("GET /api/frame", "view", f"unknown view {view!r}; views: {list(VIEWS)}")
        rec = session.published
        if rec is None:
            return JSONResponse({"error": "no frame yet"}, status_code=503)
        data = rec.png if (view, fmt) == ("composite", "png") else await run_in_threadpool(rec.encode, view, fmt)
        headers = {
            "X-Mixray-Edit-Id": str(rec.edit_id),
            "X-Mixray-Spp": str(rec.spp),
            "X-Mixray-Quality": rec.quality,
            "X-Mixray-Frame": str(rec.frame_index),
            "Cache-Control": "no-store",
        }
        media = "image/png" if fmt == "png" else "image/x-exr"
        return Response(data, media_type=media, headers=headers)

    @api
    async def pick(request: Request):
        rec = session.published
        if rec is None:
            return JSONResponse({"object": None})
        try:
            x, y = float(request.query_params["x"]), float(request.query_params["y"])
        except (KeyError, ValueError) as exc:
            raise InputError("GET /api/pick", "x", "give x and y, fractions of the image in [0, 1]") from exc
        if not (0 <= x <= 1 and 0 <= y <= 1):
            raise InputError("GET /api/pick", "x", "x and y are fractions of the image in [0, 1]")
        h, w = rec.shape_hw
        oid = int(rec.filtered.object_id[min(int(y * h), h - 1), min(int(x * w), w - 1)])
        return JSONResponse({"object": oid - 1 if oid > 0 else None, "edit_id": rec.edit_id})

    @api
    async def upload(request: Request):
        name = request.query_params.get("name", "")
        limit = config.upload_limit_bytes
        declared = request.headers.get("content-length")
        if declared is not None and int(declared) > limit:
            raise InputError(name, "upload", f"larger than the limit of {limit} bytes")
        data = bytearray()
        async for chunk in request.stream():
            data += chunk
            if len(data) > limit:
                raise InputError(name, "upload", f"larger than the limit of {limit} bytes")
        mesh = await run_in_threadpool(session.upload, name, bytes(data))
        return JSONResponse({"mesh": mesh})

    @api
    async def save(request: Request):
        body = await _json(request)
        name = body.get("name") or default_save_name(session.doc.path)
        if not isinstance(name, str) or os.path.basename(name) != name or not name.endswith(".toml"):
            raise InputError("POST /api/save", "name", "give a file name ending in .toml (saved in the scene's folder)")
        target = os.path.join(session.doc.base, name)
        if os.path.exists(target) and body.get("overwrite") is not True:
            raise InputError(target, "name", "exists: send overwrite: true to replace it (its comments are kept)")
        path = await run_in_threadpool(session.doc.save, target, session.exposure)
        return JSONResponse({"path": path})

    @api
    async def export(request: Request):
        from ..render.outputs import write_frame

        rec = session.published
        if rec is None:
            raise InputError("POST /api/export", "frame", "no frame yet")
        report = {"scene": session.doc.path, "edit_id": rec.edit_id, "spp": rec.spp, "seed": rec.seed}
        out = os.path.abspath(config.out_dir)
        paths = await run_in_threadpool(write_frame, _frame_of(rec), out, report)
        exports.clear()
        exports.update({os.path.basename(p): p for p in paths})
        return JSONResponse({"folder": out, "files": [f"/outputs/{n}" for n in exports]})

    @api
    async def playback(request: Request):
        body = await _json(request)
        await run_in_threadpool(session.playback, body.get("action"), body.get("frame"))
        return JSONResponse(scene_json()["sequence"])

    @api
    async def stats(request: Request):
        if request.method == "POST":
            values = (await _json(request)).get("latencies_s", [])
            browser_latencies.extend(float(v) for v in values if isinstance(v, (int, float)))
            del browser_latencies[:-4096]
        return JSONResponse(
            {
                "preview": latency_stats(session.scheduler.latencies_s),
                "full": latency_stats(session.scheduler.full_latencies_s),
                "browser_preview": latency_stats(browser_latencies),
                "fps": session.scheduler.fps(),
            }
        )

    async def events(websocket: WebSocket):
        await websocket.accept()
        loop = asyncio.get_running_loop()
        inbox: asyncio.Queue = asyncio.Queue()

        def notify(message):
            loop.call_soon_threadsafe(inbox.put_nowait, message)

        session.scheduler.subscribe(notify)
        try:
            await websocket.send_json({"type": "scene", **scene_json()})
            while True:
                await websocket.send_json(await inbox.get())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            session.scheduler.unsubscribe(notify)

    routes = [
        Route("/", index),
        Route("/static/{name}", static),
        Route("/outputs/{name}", output),
        Route("/api/scene", get_scene),
        Route("/api/objects", add_object, methods=["POST"]),
        Route("/api/objects/{index:int}", patch_object, methods=["PATCH"]),
        Route("/api/objects/{index:int}", delete_object, methods=["DELETE"]),
        Route("/api/objects/{index:int}/place", place_object, methods=["POST"]),
        Route("/api/environment", patch_environment, methods=["PATCH"]),
        Route("/api/frame.{fmt:str}", frame),
        Route("/api/pick", pick),
        Route("/api/upload", upload, methods=["POST"]),
        Route("/api/save", save, methods=["POST"]),
        Route("/api/export", export, methods=["POST"]),
        Route("/api/playback", playback, methods=["POST"]),
        Route("/api/stats", stats, methods=["GET", "POST"]),
        WebSocketRoute("/api/events", events),
    ]

    @contextlib.asynccontextmanager
    async def lifespan(app):
        if not session.scheduler.thread.is_alive() and not session.ready.is_set():
            session.start()
        yield
        session.stop()

    app = Starlette(routes=routes, lifespan=lifespan)
    app.add_middleware(Guard, config=config)
    return app


def _frame_of(rec):
    """A ``pipeline.Frame``-shaped view of a record, for ``render.outputs.write_frame``."""
    import numpy as np

    from ..render.composite import Layers
    from ..render.pipeline import Frame

    alpha = (1.0 - np.asarray(rec.filtered.M, np.float32))[..., None]
    layers = rec.layers or Layers(np.concatenate([rec.view("virtual"), alpha], axis=2), rec.view("matte"))
    return Frame(rec.composite, rec.buffers, rec.filtered, layers, rec.aovs, rec.exposure)
