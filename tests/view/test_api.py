"""The viewer's HTTP/JSON API through an ASGI test client: edits answer edit ids and the
frames that follow reflect them where the projection says; a saved scene renders as the
session did; requests from elsewhere, with no token or to paths outside the app are refused."""

from __future__ import annotations

import os

import numpy as np

import mixray

from .conftest import CARD_Z, FX


def card_columns(rec) -> tuple[float, float]:
    """(left, right) columns of the card's pixels (object id 1) in a frame."""
    cols = np.nonzero((rec.filtered.object_id == 1).any(axis=0))[0]
    return float(cols.min()), float(cols.max())


def test_move_answers_an_edit_id_and_the_card_moves_as_projected(viewer):
    """A move of dx at depth z parallel to the image shifts the card by fx dx / z = 6 px: its
    edges land on the same pixel columns 6 to the right (the card's edges sit mid-pixel, so
    jittered samples cannot change which column they cover: exact)."""
    session, client, _ = viewer
    before = session.wait_for(session.edit_id, "full")
    dx = 6.0 * CARD_Z / FX
    answer = client.patch("/api/objects/0", json={"translate": [dx, 0.0, CARD_Z]})
    assert answer.status_code == 200
    edit = answer.json()["edit_id"]
    assert edit > before.edit_id
    after = session.wait_for(edit, "full")
    left0, right0 = card_columns(before)
    left1, right1 = card_columns(after)
    assert (left1 - left0, right1 - right0) == (6.0, 6.0)
    frame = client.get("/api/frame.png")
    assert frame.status_code == 200 and frame.headers["content-type"] == "image/png"
    assert int(frame.headers["x-mixray-edit-id"]) >= edit and frame.content[:4] == b"\x89PNG"
    preview = session.wait_for(edit, "preview")
    assert preview.edit_id >= edit
    pick = client.get("/api/pick", params={"x": (left1 + right1 + 1) / 2 / 48, "y": 0.5}).json()
    assert pick["object"] == 0


def test_save_renders_as_the_session_did(viewer, card_scene):
    """Move, re-material and turn the map; the saved TOML (the file's comments and keys kept)
    rendered afresh at its seed equals the session's first full frame after the last edit
    to 1e-4 of the image's peak (the same samples and the same geometry: float rounding)."""
    session, client, _ = viewer
    client.patch("/api/objects/0", json={"translate": [0.03, -0.02, 0.75], "rotate": [0.0, 20.0, 0.0]})
    material = {"type": "phong", "albedo": [0.3, 0.3, 0.3], "exponent": 64, "specular": [0.4, 0.4, 0.4]}
    assert client.patch("/api/objects/0", json={"material": material}).status_code == 200
    last = client.patch("/api/environment", json={"rotation": [0.0, 60.0, 0.0], "exposure": 1.25}).json()["edit_id"]
    rec = session.wait_for(last, "full")
    saved = client.post("/api/save", json={}).json()["path"]
    assert saved != str(card_scene)
    text = open(saved).read()
    assert "# turned in the session" in text and "rotation = [0.0, 60.0, 0.0]" in text and "exposure = 1.25" in text
    frame = mixray.Renderer(mixray.load_scene(saved)).render()
    peak = float(np.abs(frame.composite).max())
    assert np.abs(frame.composite - rec.composite).max() <= 1e-4 * peak
    again = client.post("/api/save", json={"name": "scene.edited.toml"})
    assert again.status_code == 400 and "overwrite" in again.json()["error"]


def test_add_delete_and_bad_input_keep_serving(viewer, tmp_path):
    session, client, config = viewer
    added = client.post("/api/objects", json={"mesh": "card.obj", "translate": [0.1, 0.05, 0.7], "scale": 0.3})
    assert added.status_code == 200 and added.json()["index"] == 1
    assert len(client.get("/api/scene").json()["objects"]) == 2
    assert client.delete("/api/objects/1").status_code == 200
    bad = client.patch("/api/objects/0", json={"translate": [0, "a", 1]})
    assert bad.status_code == 400 and "translate" in bad.json()["error"]
    outside = client.post("/api/objects", json={"mesh": "../../etc/passwd.obj"})
    assert outside.status_code == 400
    big = client.post("/api/upload?name=big.obj", content=b"v 0 0 0\n" * 1000)
    assert big.status_code == 400 and "limit" in big.json()["error"]
    gltf = (
        b'{"asset": {"version": "2.0"}, "buffers": [{"uri": "/etc/passwd", "byteLength": 4}], "bufferViews": '
        b'[{"buffer": 0, "byteLength": 4}], "accessors": [{"bufferView": 0, "componentType": 5126, "count": 1, '
        b'"type": "SCALAR"}], "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}], "nodes": [{"mesh": 0}], '
        b'"scenes": [{"nodes": [0]}]}'
    )
    refused = client.post("/api/upload?name=evil.gltf", content=gltf)
    assert (
        refused.status_code == 400 and "/etc/passwd" in refused.json()["error"] and "refused" in refused.json()["error"]
    )
    with open(f"{session.doc.base}/card.obj", "rb") as fh:
        ok = client.post("/api/upload?name=card2.obj", content=fh.read())
    assert ok.json()["mesh"] == "upload/card2.obj"
    index = client.post("/api/objects", json={"mesh": "upload/card2.obj", "translate": [0, 0, 0.9]}).json()["index"]
    saved = client.post("/api/save", json={"name": "with_upload.toml"}).json()["path"]
    assert os.path.isfile(os.path.join(os.path.dirname(saved), "card2.obj"))  # copied beside it
    assert len(mixray.load_scene(saved).objects) == 2 and 'mesh = "card2.obj"' in open(saved).read()
    assert client.delete(f"/api/objects/{index}").status_code == 200
    assert client.get("/api/scene").status_code == 200 and len(session.doc.objects) == 1


def test_foreign_requests_are_refused(viewer):
    """No token, a foreign Origin (another page in the browser) and a foreign Host (DNS
    rebinding: evil.example resolving to 127.0.0.1) are all refused; so is any path that
    is not one of the app's own assets or exports."""
    from starlette.testclient import TestClient
    from starlette.websockets import WebSocketDisconnect

    _, client, config = viewer
    bare = TestClient(client.app, base_url="http://127.0.0.1:8000")
    assert bare.get("/api/scene").status_code == 403
    assert bare.get("/").status_code == 403
    assert bare.get(f"/?token={config.token}").status_code == 200
    foreign = {"origin": "http://evil.example"}
    assert client.patch("/api/objects/0", json={"scale": 2.0}, headers=foreign).status_code == 403
    assert client.post("/api/save", json={}, headers=foreign).status_code == 403
    rebinding = TestClient(client.app, base_url="http://evil.example:8000", headers={"x-mixray-token": config.token})
    assert rebinding.get("/api/frame.png").status_code == 403
    same = {"origin": "http://127.0.0.1:8000"}
    assert client.get("/api/scene", headers=same).status_code == 200
    for path in ("/static/../session.py", "/static/%2e%2e%2fsession.py", "/outputs/..%2f..%2fscene.toml", "/static/x"):
        assert client.get(path).status_code == 404, path
    try:
        with client.websocket_connect(
            "ws://127.0.0.1:8000/api/events", headers={**foreign, "x-mixray-token": config.token}
        ) as ws:
            ws.receive_json()
        raise AssertionError("a foreign WebSocket was accepted")
    except WebSocketDisconnect:
        pass
    with client.websocket_connect(
        "ws://127.0.0.1:8000/api/events", headers={**same, "x-mixray-token": config.token}
    ) as ws:
        assert ws.receive_json()["type"] == "scene"
