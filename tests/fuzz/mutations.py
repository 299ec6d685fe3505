"""Hypothesis strategies that turn a valid file into a hostile one: truncation at a random
offset, byte flips, header fields replaced by huge declared sizes, and hostile TOML values."""

from __future__ import annotations

import re
import struct
import zlib

from hypothesis import strategies as st

HUGE = (2**15 + 1, 2**20, 2**31 - 1, 10**6)  # declared sizes past the limits (and one past int32)


def truncated(data: bytes):
    return st.integers(0, len(data) - 1).map(lambda n: data[:n])


def flipped(data: bytes):
    def flip(edits):
        b = bytearray(data)
        for offset, value in edits:
            b[offset] = value
        return bytes(b)

    return st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 255)), min_size=1, max_size=8).map(flip)


def png_resized(data: bytes, width: int, height: int) -> bytes:
    """A PNG whose IHDR declares ``width`` x ``height`` (CRC recomputed, so the header reads)."""
    ihdr = bytearray(data[12:29])  # b"IHDR" + 13 bytes
    ihdr[4:12] = struct.pack(">II", width, height)
    return data[:12] + bytes(ihdr) + struct.pack(">I", zlib.crc32(bytes(ihdr))) + data[33:]


def hdr_resized(data: bytes, width: int, height: int) -> bytes:
    return re.sub(rb"\n-Y \d+ \+X \d+\n", f"\n-Y {height} +X {width}\n".encode(), data, count=1)


def exr_resized(data: bytes, width: int, height: int) -> bytes:
    """An EXR whose dataWindow (and displayWindow) declare ``width`` x ``height``."""
    for name in (b"dataWindow\0box2i\0", b"displayWindow\0box2i\0"):
        i = data.index(name) + len(name) + 4  # after the attribute's size
        x0, y0 = struct.unpack("<ii", data[i : i + 8])
        data = data[: i + 8] + struct.pack("<ii", x0 + width - 1, y0 + height - 1) + data[i + 16 :]
    return data


def ply_recounted(data: bytes, element: str, count: int) -> bytes:
    return re.sub(rf"element {element} \d+".encode(), f"element {element} {count}".encode(), data, count=1)


RESIZERS = {".png": png_resized, ".hdr": hdr_resized, ".exr": exr_resized}


def resized(data: bytes, ext: str):
    size = st.sampled_from(HUGE)
    return st.tuples(size, size).map(lambda wh: RESIZERS[ext](data, *wh))


def mutated(data: bytes, ext: str):
    """The valid file, truncated, byte-flipped, or (images, PLY) with a huge declared size."""
    options = [st.just(data), truncated(data), flipped(data)]
    if ext in RESIZERS:
        options.append(resized(data, ext))
    if ext == ".ply":
        options.append(
            st.tuples(st.sampled_from(["vertex", "face"]), st.sampled_from((0, 5, 2**31, 10**12))).map(
                lambda ec: ply_recounted(data, *ec)
            )
        )
    return st.one_of(options)


finite = st.floats(-1e6, 1e6, allow_nan=False)
hostile_scalar = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e308, -1e308, 1e-320, 2**62, "auto", ""]),
    st.text(max_size=12),
)
hostile_value = st.recursive(
    hostile_scalar,
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8,
)
file_name = st.one_of(
    st.sampled_from(["missing.png", "", ".", "..", "/", "does/not/exist.hdr", "ünïcødé-文件.png", "a\x00b.png"]),
    st.text(min_size=1, max_size=20),
)


@st.composite
def text_lines_mutated(draw, text: str):
    """A text file's lines with fields replaced by hostile tokens, lines dropped or
    repeated, non-UTF-8 bytes, or the file truncated / byte-flipped."""
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        fields = lines[i].split()
        kind = draw(st.sampled_from(["field", "drop_field", "drop_line", "repeat_line", "blank"]))
        if kind == "field" and fields:
            j = draw(st.integers(0, len(fields) - 1))
            fields[j] = draw(
                st.one_of(st.sampled_from(["nan", "inf", "-1", "1e400", "0", "", "#", ","]), st.text(max_size=8))
            )
            lines[i] = " ".join(fields)
        elif kind == "drop_field" and fields:
            lines[i] = " ".join(fields[:-1])
        elif kind == "drop_line" and len(lines) > 1:
            del lines[i]
        elif kind == "repeat_line":
            lines.insert(i, lines[i])
        else:
            lines[i] = ""
    data = ("\n".join(lines) + "\n").encode("utf-8", "surrogatepass")
    return draw(st.one_of(st.just(data), truncated(data), flipped(data)))
