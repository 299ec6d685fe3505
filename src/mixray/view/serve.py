"""``mixray view``: one session served by uvicorn until Ctrl-C."""

from __future__ import annotations

import socket
import threading
import warnings
import webbrowser

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def serve(
    scene_path: str, host: str = "127.0.0.1", port: int = 8000, open_browser: bool = True, out_dir: str = "out/view"
):
    """Load the scene (InputError before the server starts), print the session's URL with its
    token and serve until interrupted; the render thread is stopped on the way out."""
    import uvicorn

    from .app import ViewConfig, create_app
    from .session import Session

    session = Session(scene_path)
    hosts = ["127.0.0.1", "localhost", "[::1]"]
    if host not in LOOPBACK:
        warnings.warn(
            f"mixray view is listening on {host}: anyone who can reach it and has the URL's token can edit and save",
            stacklevel=2,
        )
        names = {host} if host not in ("0.0.0.0", "::") else {socket.gethostname(), socket.getfqdn()}
        hosts += sorted(f"[{h}]" if ":" in h else h for h in names)
    config = ViewConfig(port=port, hosts=tuple(hosts), out_dir=out_dir)
    url = (
        f"http://127.0.0.1:{port}/?token={config.token}"
        if host in LOOPBACK or host in ("0.0.0.0", "::")
        else (f"http://{hosts[-1]}:{port}/?token={config.token}")
    )
    print(f"mixray view: {scene_path}\n  open {url}\n  Ctrl-C stops", flush=True)
    if open_browser:
        threading.Timer(1.0, webbrowser.open, (url,)).start()
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(session, config), host=host, port=port, log_level="warning", timeout_graceful_shutdown=2
        )
    )
    try:
        server.run()
    finally:
        session.stop()
