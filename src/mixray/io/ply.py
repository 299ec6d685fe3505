"""PLY mesh files checked before Mitsuba reads them: Mitsuba's reader allocates what the
header declares and trusts the face indices (an index past the vertices corrupts memory),
so the declared counts are bounded by the file's size and the faces checked first."""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError

MAX_PLY_HEADER_BYTES = 65536  # a header longer than this is refused
PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
PLY_TYPE_BYTES = {
    **dict.fromkeys(("char", "uchar", "int8", "uint8"), 1),
    **dict.fromkeys(("short", "ushort", "int16", "uint16"), 2),
    **dict.fromkeys(("int", "uint", "int32", "uint32", "float", "float32"), 4),
    **dict.fromkeys(("double", "float64"), 8),
}


def _header(path: str, field: str) -> tuple[str, list[tuple[str, int, int]], int]:
    """(format, [(element, count, least bytes per item)], header length in bytes)."""
    with open(path, "rb") as fh:
        head = fh.read(MAX_PLY_HEADER_BYTES)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise InputError(path, field, f"not a PLY file ('ply' ... 'end_header' within {MAX_PLY_HEADER_BYTES} bytes)")
    length = head.find(b"\n", end) + 1 or len(head)
    fmt, elements = None, []
    for number, raw in enumerate(head[:end].decode("ascii", "replace").splitlines(), 1):
        words = raw.split()
        where = f"{field} (header line {number})"
        if not words or words[0] in ("ply", "comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in PLY_FORMATS:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append([words[1], int(words[2]), 0])
        elif words[0] == "property" and elements and len(words) >= 3:
            types = words[2:4] if words[1] == "list" else words[1:2]
            if words[1] == "list" and len(words) != 5 or any(t not in PLY_TYPE_BYTES for t in types):
                raise InputError(path, where, f"bad property {raw.strip()!r}")
            # binary: the scalar, or the list's count (a list may be empty); ascii: a digit and a separator
            elements[-1][2] += PLY_TYPE_BYTES[types[0]] if fmt != "ascii" else 2
        else:
            raise InputError(path, where, f"unexpected header line {raw.strip()!r}")
    if fmt is None:
        raise InputError(path, field, f"no 'format' line (one of {PLY_FORMATS})")
    return fmt, [tuple(e) for e in elements], length


def check_ply(path: str, field: str) -> None:
    """InputError naming ``field`` unless the PLY file's declared element counts fit in its
    size, its faces index existing vertices, and its vertex positions are finite."""
    _, elements, length = _header(path, field)
    body, need = os.path.getsize(path) - length, 0
    for name, count, least in elements:
        need += count * least
        if need > body + 1:  # + 1: an ascii file's last value needs no separator
            raise InputError(
                path,
                f"{field} (element {name!r})",
                f"declares {count} items: with the elements before it at least {need} bytes, "
                f"but the file has {body} after its header",
            )
    import trimesh

    try:
        mesh = trimesh.load(path, file_type="ply", force="mesh", process=False)
        vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    except Exception as exc:
        raise InputError(path, field, f"cannot read PLY: {' '.join(str(exc).split()) or type(exc).__name__}") from exc
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        bad = int(faces.min()) if faces.min() < 0 else int(faces.max())
        raise InputError(path, field, f"a face indexes vertex {bad}, outside the {len(vertices)} vertices")
    if not np.all(np.isfinite(vertices)):
        raise InputError(path, field, "vertex positions have NaN/Inf")
