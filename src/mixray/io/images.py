"""Image files: sRGB coding, reading any supported image, EXR and PNG writing."""

from __future__ import annotations

import os

import mitsuba as mi
import numpy as np

from ..errors import InputError


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB decoding of values in [0, 1]."""
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """sRGB encoding, clipped to [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


def read_image(path: str, field: str) -> np.ndarray:
    """The pixels of an image file as stored (EXR / HDR through Mitsuba, others through
    imageio); a missing or unreadable file is an InputError naming ``field``."""
    if not os.path.isfile(path):
        raise InputError(path, field, "file not found")
    try:
        if path.lower().endswith((".exr", ".hdr")):
            return np.array(mi.Bitmap(path), dtype=np.float32)
        import imageio.v3 as iio

        return np.asarray(iio.imread(path))
    except Exception as exc:
        raise InputError(path, field, f"cannot read image: {exc}") from exc


def write_exr(path: str, channels: dict[str, np.ndarray]) -> None:
    """Multi-channel EXR (ZIP): arrays H x W or H x W x 3 / 4 (named .R .G .B .A), float32,
    or uint32 where they are (object ids)."""
    import OpenEXR

    flat: dict[str, np.ndarray] = {}
    for name, arr in channels.items():
        arr = np.ascontiguousarray(arr, dtype=np.uint32 if np.asarray(arr).dtype == np.uint32 else np.float32)
        if arr.ndim == 2:
            flat[name] = arr
        else:
            for i, c in enumerate("RGBA"[: arr.shape[2]]):
                flat[f"{name}.{c}" if name else c] = np.ascontiguousarray(arr[..., i])
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, flat) as f:
        f.write(path)


def read_exr(path: str) -> dict[str, np.ndarray]:
    """Channels of an EXR as name -> H x W arrays (float32, uint32 ids; RGB groups split by name)."""
    import OpenEXR

    with OpenEXR.File(path, separate_channels=True) as f:
        return {
            k: np.array(v.pixels, dtype=np.uint32 if v.pixels.dtype == np.uint32 else np.float32)
            for k, v in f.channels().items()
        }


def write_png(path: str, linear_rgb: np.ndarray) -> None:
    """8-bit sRGB PNG of a linear image (clipped to [0, 1])."""
    import imageio.v3 as iio

    iio.imwrite(path, (linear_to_srgb(linear_rgb) * 255 + 0.5).astype(np.uint8), extension=".png")
