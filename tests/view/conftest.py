"""A small scene for the viewer's tests: a square card facing the camera 0.8 m away in front
of a real plate 1 m away (48 x 36 pixels), so that a move parallel to the image moves the
card's pixels by exactly fx dx / z."""

from __future__ import annotations

import numpy as np
import pytest

W, H, FX, CARD_Z = 48, 36, 60.0, 0.8
CARD_OBJ = "v -0.1 -0.1 0\nv 0.1 -0.1 0\nv 0.1 0.1 0\nv -0.1 0.1 0\nf 1 3 2\nf 1 4 3\n"

SCENE = """# the viewer's test scene
[capture]
color = "rgb.png"
depth = "depth.png"
depth_scale = 5000.0
intrinsics = [60.0, 60.0, 23.5, 17.5]
exposure = 1.0

[envmap]
path = "env.exr"
rotation = [0.0, 0.0, 0.0]  # turned in the session

[[object]]
name = "card"  # faces the camera
mesh = "card.obj"
translate = [0.0, 0.0, 0.8]
scale = 1.0
[object.material]
type = "diffuse"
albedo = [0.7, 0.5, 0.3]

[render]
aa = 4
secondary = 4
seed = 3
"""


@pytest.fixture(scope="module")
def card_scene(tmp_path_factory):
    """The scene file's path (its folder holds the images, the map and card.obj)."""
    import imageio.v3 as iio

    from mixray.io.images import write_exr

    folder = tmp_path_factory.mktemp("view")
    rng = np.random.default_rng(0)
    iio.imwrite(folder / "rgb.png", rng.integers(90, 160, (H, W, 3), dtype=np.uint8))
    iio.imwrite(folder / "depth.png", np.full((H, W), 5000, np.uint16))
    env = np.ones((16, 32, 3), np.float32)
    env[2:5, 10:14] = 40.0  # a light above and to the side: the card casts a shadow
    write_exr(str(folder / "env.exr"), {"": env})
    (folder / "card.obj").write_text(CARD_OBJ)
    (folder / "scene.toml").write_text(SCENE)
    return folder / "scene.toml"


@pytest.fixture(scope="module")
def viewer(card_scene):
    """(session, TestClient carrying the token, config) of a running session on ``card_scene``:
    no accumulation, so the published full frame is the first one after each edit."""
    from starlette.testclient import TestClient

    from mixray.view.app import ViewConfig, create_app
    from mixray.view.session import Session, ViewSettings

    session = Session(str(card_scene), ViewSettings(preview_scale=2, settle_s=0.05, max_frames=1))
    config = ViewConfig(port=8000, out_dir=str(card_scene.parent / "export"), upload_limit_bytes=4096)
    app = create_app(session, config)
    with TestClient(app, base_url="http://127.0.0.1:8000", headers={"x-mixray-token": config.token}) as client:
        assert session.ready.wait(300) and not session.errors
        yield session, client, config
