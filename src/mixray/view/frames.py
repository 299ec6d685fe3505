"""Finished frames of a session and their views as images: the composite, the compositor
layers, the filtered irradiance buffers, the filter's widths and the object ids, encoded as
PNG (sRGB 8-bit) or EXR (linear floats)."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..io.images import linear_to_srgb, write_exr

E_VIEWS = ("E_dir_rv", "E_ind_rv", "E_dir_v", "E_ind_v", "E_dir_r", "E_ind_r")
SIGMA_VIEWS = tuple(f"sigma_{k}" for k in ("E_dir_rv", "E_ind_rv", "E_dir_v", "E_ind_v"))
VIEWS = ("composite", "virtual", "matte", *E_VIEWS, *SIGMA_VIEWS, "object_id", "culled")


@dataclass
class FrameRecord:
    """One finished frame: what it reflects (``edit_id``, the sequence frame), how it was made
    (``quality`` "preview" / "full", ``spp`` samples per pixel in all) and its arrays."""

    edit_id: int
    quality: str
    spp: int
    frame_index: int
    composite: np.ndarray  # H x W x 3, camera units
    buffers: object  # Buffers (numpy), the tracer's (accumulated: their combination)
    filtered: object  # Buffers (numpy), after the filter
    layers: object | None  # Layers; None for accumulated frames
    aovs: dict
    exposure: float
    seed: int
    t_done: float  # time.monotonic() when encoded
    culled: np.ndarray | None = None  # H x W bool: pixels influence culling left to the plate
    png: bytes = b""
    _cache: dict = field(default_factory=dict)

    @property
    def shape_hw(self) -> tuple[int, int]:
        return self.composite.shape[:2]

    def view(self, name: str) -> np.ndarray:
        """The view ``name`` (one of VIEWS) as H x W x 3 float32: linear camera units for the
        images, the value itself for matte, sigma (pixels) and object ids."""
        if name == "composite":
            return self.composite
        if name == "virtual":
            if self.layers is None:
                return self.composite * (1.0 - self.filtered.M)[..., None]
            return self.layers.virtual_rgba[..., :3]
        if name == "matte":
            if self.layers is None:
                return np.ones_like(self.composite)
            return self.layers.matte
        if name in E_VIEWS:
            return np.asarray(getattr(self.filtered, name), np.float32) * np.float32(self.exposure)
        if name in SIGMA_VIEWS:
            sigma = self.aovs.get(f"sigma_px_{name.removeprefix('sigma_')}")
            sigma = np.zeros(self.shape_hw, np.float32) if sigma is None else np.asarray(sigma, np.float32)
            return np.repeat(sigma[..., None], 3, axis=2)
        if name == "object_id":
            ids = np.asarray(self.filtered.object_id, np.float32)
            return np.repeat(ids[..., None], 3, axis=2)
        if name == "culled":
            culled = np.zeros(self.shape_hw, bool) if self.culled is None else self.culled
            return np.repeat(culled[..., None].astype(np.float32), 3, axis=2)
        raise KeyError(name)

    def encode(self, name: str, fmt: str) -> bytes:
        """View ``name`` as PNG or EXR bytes (cached per frame)."""
        key = (name, fmt)
        if key not in self._cache:
            self._cache[key] = (
                encode_exr(self.view(name)) if fmt == "exr" else encode_png(display(name, self.view(name)))
            )
        return self._cache[key]


def display(name: str, values: np.ndarray) -> np.ndarray:
    """A view's values mapped to linear [0, 1] display values: images as they are, the matte
    halved (1 = unchanged plate at mid grey), widths over the widest, ids by a fixed palette."""
    if name == "matte":
        return np.clip(values * 0.5, 0.0, 1.0)
    if name in SIGMA_VIEWS:
        return values / max(float(values.max()), 1e-6)
    if name == "object_id":
        ids = values[..., 0].astype(np.int64)
        palette = np.random.default_rng(7).uniform(0.2, 1.0, (int(ids.max()) + 1, 3)).astype(np.float32)
        palette[0] = 0.0
        return palette[ids]
    return values


def encode_png(linear_rgb: np.ndarray) -> bytes:
    """8-bit sRGB PNG bytes of a linear RGB image (values clipped to [0, 1])."""
    srgb = np.round(np.clip(linear_to_srgb(np.clip(linear_rgb, 0.0, 1.0)), 0.0, 1.0) * 255.0).astype(np.uint8)
    ok, data = cv2.imencode(".png", np.ascontiguousarray(srgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()


def encode_exr(rgb: np.ndarray) -> bytes:
    """EXR bytes of a float RGB image (``io.images.write_exr`` through a temporary file)."""
    fd, path = tempfile.mkstemp(suffix=".exr")
    os.close(fd)
    try:
        write_exr(path, {"": np.ascontiguousarray(rgb, np.float32)})
        with open(path, "rb") as fh:
            return fh.read()
    finally:
        os.remove(path)
