"""The page in a real browser: headless Chromium (Debian's package, driven by Playwright)
loads it, drags the card across the image, and the screenshot shows the card under the
cursor where it was let go, with no console errors."""

from __future__ import annotations

import shutil
import threading
import time

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium")


def card_centre_column(png: bytes) -> float:
    """Mean column (canvas pixels) of the card's colour (albedo 0.7 / 0.5 / 0.3: red well
    above blue, where the plate is grey) in a screenshot of the canvas."""
    import cv2

    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.float32)
    card = bgr[..., 2] - bgr[..., 0] > 40
    assert card.sum() > 500, "the card is not in the screenshot"
    return float(np.nonzero(card)[1].mean())


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (scripts/setup.sh installs it)")
def test_drag_in_the_browser_moves_the_card(card_scene):
    import uvicorn
    from playwright.sync_api import sync_playwright

    from mixray.view.app import ViewConfig, create_app
    from mixray.view.session import Session, ViewSettings

    session = Session(str(card_scene), ViewSettings(preview_scale=2, settle_s=0.1, max_frames=1))
    config = ViewConfig(port=8765, out_dir=str(card_scene.parent / "export"))
    server = uvicorn.Server(
        uvicorn.Config(create_app(session, config), host="127.0.0.1", port=8765, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    errors = []
    try:
        while not server.started:
            time.sleep(0.05)
        assert session.ready.wait(300) and not session.errors
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1100, "height": 700})
            page.on("console", lambda m: m.type == "error" and errors.append(m.text))
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"http://127.0.0.1:8765/?token={config.token}")
            page.wait_for_function("document.getElementById('status').textContent.includes('full')", timeout=60000)
            canvas = page.locator("#frame")
            box = canvas.bounding_box()
            before = card_centre_column(canvas.screenshot())
            x0, y0 = box["x"] + before, box["y"] + box["height"] / 2
            x1 = box["x"] + box["width"] * 0.25
            page.mouse.move(x0, y0)
            page.mouse.down()
            for k in range(1, 9):
                page.mouse.move(x0 + (x1 - x0) * k / 8, y0)
                time.sleep(0.05)
            page.mouse.up()
            page.wait_for_function(
                f"(() => {{ const t = document.getElementById('status').textContent;"
                f" return t.includes('full') && Number(t.split(' ')[1]) >= {session.edit_id}; }})()",
                timeout=60000,
            )
            after = card_centre_column(canvas.screenshot())
            browser.close()
        # Let go at a quarter of the width: the card's centre lands under the cursor (to the
        # card's 1/4 width: the real surface under it is the plate, the card dropped on it).
        assert before > 0.4 * box["width"]
        assert abs(after - box["width"] * 0.25) < 40
        assert errors == []
    finally:
        server.should_exit = True
        thread.join(30)
