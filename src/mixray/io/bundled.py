"""The demo's data, shipped inside the package (``mixray/data/desk``)."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def demo_folder() -> Path:
    """The folder of the bundled demo scene and its variants (``scene_sun.toml``, ``scene_glossy.toml``)."""
    return Path(str(files("mixray") / "data" / "desk"))


def demo_scene_path() -> Path:
    """The bundled demo scene file: Spot on the TUM freiburg2 desk under a CC0 HDR."""
    return demo_folder() / "scene.toml"
