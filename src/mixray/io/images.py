"""Image files: sRGB coding, reading any supported image (its declared size bounded before
decoding), EXR and PNG writing."""

from __future__ import annotations

import os
import re

import mitsuba as mi
import numpy as np

from ..errors import InputError

# Bounds on a declared image size, checked from the file's header before any pixel is
# decoded (docs/scene-format.md, "Limits"): 2^26 pixels is an 8192 x 8192 image (768 MiB as
# float32 RGB), 2^15 pixels a side allows 32768 x 2048 panoramas.
MAX_IMAGE_PIXELS = 2**26
MAX_IMAGE_SIDE = 2**15
HEADER_BYTES = 65536  # a Radiance HDR header longer than this is refused
_HDR_RESOLUTION = re.compile(rb"^([-+])([XY]) +(\d+) +([-+])([XY]) +(\d+)$")


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB decoding of values in [0, 1]."""
    return np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """sRGB encoding, clipped to [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055).astype(np.float32)


def _hdr_size(path: str) -> tuple[int, int]:
    """(width, height) from a Radiance HDR's resolution line (the line after the blank line
    that ends its header)."""
    with open(path, "rb") as fh:
        head = fh.read(HEADER_BYTES)
    end = head.find(b"\n\n")
    line = head[end + 2 :].split(b"\n", 1)[0].strip() if end >= 0 else b""
    m = _HDR_RESOLUTION.match(line)
    if m is None or m[2] == m[5]:
        raise ValueError(f"no resolution line (such as '-Y 512 +X 1024') within the first {HEADER_BYTES} bytes")
    sizes = {m[2]: int(m[3]), m[5]: int(m[6])}
    return sizes[b"X"], sizes[b"Y"]


def _exr_size(path: str) -> tuple[int, int]:
    """(width, height) of an EXR's data window (first part), from its header alone."""
    import OpenEXR

    with OpenEXR.File(path, header_only=True) as f:
        lo, hi = f.header()["dataWindow"]
    return int(hi[0]) - int(lo[0]) + 1, int(hi[1]) - int(lo[1]) + 1


def _pil_size(path: str) -> tuple[int, int]:
    """(width, height) of a PNG / JPEG / TIFF from its header (PIL opens lazily)."""
    from PIL import Image

    with Image.open(path) as im:
        return im.size


def image_size(path: str, field: str) -> tuple[int, int]:
    """Declared (width, height) of an image file, read from its header only; an InputError
    naming ``field`` if it cannot be read or exceeds MAX_IMAGE_SIDE / MAX_IMAGE_PIXELS."""
    ext = os.path.splitext(path)[1].lower()
    reader = {".hdr": _hdr_size, ".exr": _exr_size}.get(ext, _pil_size)
    try:
        width, height = reader(path)
    except Exception as exc:
        raise InputError(path, field, f"cannot read the image header: {_one_line(exc)}") from exc
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE and width * height <= MAX_IMAGE_PIXELS):
        raise InputError(
            path,
            field,
            f"declared size {width}x{height} is outside the limits (1 to {MAX_IMAGE_SIDE} a side, "
            f"at most {MAX_IMAGE_PIXELS} pixels)",
        )
    return width, height


def _one_line(exc: Exception) -> str:
    """An exception's message on one line (libraries' messages may span several)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def read_image(path: str, field: str) -> np.ndarray:
    """The pixels of an image file as stored (EXR / HDR through Mitsuba, others through
    imageio); a missing, unreadable or oversized file is an InputError naming ``field``."""
    if not os.path.isfile(path):
        raise InputError(path, field, "file not found")
    width, height = image_size(path, field)
    try:
        if path.lower().endswith((".exr", ".hdr")):
            img = np.array(mi.Bitmap(path), dtype=np.float32)
        else:
            import imageio.v3 as iio

            img = np.asarray(iio.imread(path, index=0))
    except Exception as exc:
        raise InputError(path, field, f"cannot read image: {_one_line(exc)}") from exc
    if img.shape[:2] != (height, width):
        raise InputError(path, field, f"decoded {img.shape[1::-1]} pixels but the header declares {width}x{height}")
    return img


def read_linear_rgb(path: str, field: str) -> tuple[np.ndarray, bool]:
    """(H x W x 3 float32 linear RGB, integer-coded) of an image file: 8/16-bit images are
    sRGB-decoded (integer-coded: display values, clipped at white), EXR / HDR kept as
    stored; grey repeats to RGB, alpha is dropped."""
    img = read_image(path, field)
    if img.dtype == bool:  # 1-bit images
        img = img.astype(np.uint8) * np.uint8(255)
    if img.ndim == 3 and img.shape[2] in (1, 2):  # grey, grey + alpha
        img = img[..., 0]
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] < 3:
        raise InputError(path, field, f"expected an RGB image, got shape {img.shape}")
    img = img[..., :3]
    if img.dtype in (np.uint8, np.uint16):
        return srgb_to_linear(img.astype(np.float32) / np.iinfo(img.dtype).max), True
    return img.astype(np.float32), False


def write_exr(path: str, channels: dict[str, np.ndarray], half: bool = False) -> None:
    """Multi-channel EXR (ZIP): arrays H x W or H x W x 3 / 4 (named .R .G .B .A), float32
    (float16 with ``half``), or uint32 where they are (object ids)."""
    import OpenEXR

    flat: dict[str, np.ndarray] = {}
    floats = np.float16 if half else np.float32
    for name, arr in channels.items():
        arr = np.ascontiguousarray(arr, dtype=np.uint32 if np.asarray(arr).dtype == np.uint32 else floats)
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
    """8-bit sRGB PNG of a linear image (clipped to [0, 1]), through OpenCV (a quarter of
    imageio's time, and no imageio import on a render's path)."""
    import cv2

    srgb = (linear_to_srgb(linear_rgb) * 255 + 0.5).astype(np.uint8)
    if not cv2.imwrite(
        path, np.ascontiguousarray(srgb[..., ::-1] if srgb.ndim == 3 else srgb), [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ):
        raise OSError(f"{path}: OpenCV could not write the PNG")
