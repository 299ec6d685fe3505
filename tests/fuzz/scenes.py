"""Hypothesis strategy of hostile scene cases: the base scene (files.base_scene) with a
variant input, TOML values replaced, files renamed or mutated, and its text mutated."""

from __future__ import annotations

import copy
import os

from hypothesis import strategies as st

from .files import SIZES, base_files, base_scene, toml_document
from .mutations import file_name, finite, flipped, hostile_value, mutated, truncated

# (table path, key, value): inputs that are valid files but hostile content.
VARIANTS = [
    None,
    (("capture",), "color", "rgb.jpg"),
    (("capture",), "color", "rgb.exr"),
    (("capture",), "depth", "depth.exr"),
    (("capture",), "depth", "depth_small.png"),  # depth of another size than colour
    (("capture",), "depth", "depth_zero.png"),  # all-zero depth
    (("envmap",), "path", "env.exr"),
    (("envmap",), "path", "env_ldr.png"),  # 8-bit panorama
    (("envmap",), "path", "env_black.hdr"),  # all-black environment
    (("object", 0), "mesh", "tetra_bin.ply"),
    (("object", 0), "mesh", "tetra.obj"),
    (("object", 0), "mesh", "zero_area.ply"),  # zero-area triangles
    (("object", 0), "mesh", "zero_area.obj"),
    (("object", 0), "mesh", "nan.ply"),  # NaN vertices
    (("capture",), "exposure", "auto"),
    (("envmap",), "up", [0.0, -1.0, 0.0]),
]
KEYS = {
    ("capture",): ["color", "depth", "depth_scale", "intrinsics", "pose", "exposure"],
    ("envmap",): ["path", "rotation", "up", "yaw", "scale"],
    ("object", 0): ["mesh", "translate", "rotate", "scale", "name", "material"],
    ("object", 0, "material"): ["type", "albedo", "texture", "exponent", "specular"],
    ("render",): ["aa", "secondary", "seed", "ss_start", "ss_growth", "ss_steps", "ss_thickness", "real_geometry"],
    (): ["capture", "envmap", "object", "render", "sequence"],
}
PATH_KEYS = {"color", "depth", "path", "mesh", "texture"}
UNICODE_NAMES = ["颜色 ünïcødé", "space name", "émoji-🌍", "-dash", "ﬁ"]


def _table(doc, where):
    for k in where:
        doc = doc[k]
    return doc


def _value_for(key: str):
    """Hostile values for a key: any type, and (for paths, vectors) the near misses."""
    near = {
        **dict.fromkeys(PATH_KEYS, file_name),
        **dict.fromkeys(
            ["intrinsics", "pose", "rotation", "up", "translate", "rotate", "albedo", "specular", "scale"],
            st.lists(st.one_of(finite, st.floats()), max_size=8),
        ),
    }
    return st.one_of(hostile_value, near.get(key, finite))


@st.composite
def scene_case(draw, render_safe: bool = False):
    """(files: name -> bytes, the scene file's name). ``render_safe`` keeps the sample
    counts at their base values (huge ones are slow, not hostile) and one image size."""
    size = draw(st.sampled_from(SIZES))
    files, doc = base_files(size), copy.deepcopy(base_scene(size))
    variant = draw(st.sampled_from(VARIANTS))
    if variant is not None:
        _table(doc, variant[0])[variant[1]] = variant[2]
    for _ in range(draw(st.integers(0, 2))):
        where = draw(st.sampled_from(sorted(KEYS)))
        key = draw(st.sampled_from(KEYS[where]))
        if render_safe and where == ("render",) and key in ("aa", "secondary", "ss_steps"):
            continue
        try:
            table = _table(doc, where)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier replacement removed the table
        if not isinstance(table, dict):
            continue
        action = draw(st.sampled_from(["replace", "replace", "delete", "unknown"]))
        if action == "delete":
            table.pop(key, None)
        elif action == "unknown":
            table[draw(st.text(min_size=1, max_size=8))] = draw(hostile_value)
        else:
            table[key] = draw(_value_for(key))
    named = [t[k] for t, k in _named_files(doc) if isinstance(t.get(k), str) and t[k] in files]
    if named and draw(st.booleans()):  # rename a referenced file to a unicode name
        old = draw(st.sampled_from(named))
        new = draw(st.sampled_from(UNICODE_NAMES)) + os.path.splitext(old)[1]
        files[new] = files[old]
        for t, k in _named_files(doc):
            if t.get(k) == old:
                t[k] = new
    named = [t[k] for t, k in _named_files(doc) if isinstance(t.get(k), str) and t[k] in files]
    if named and draw(st.integers(0, 2)) == 2:  # mutate a referenced file's bytes
        name = draw(st.sampled_from(named))
        files[name] = draw(mutated(files[name], os.path.splitext(name)[1].lower()))
    text = toml_document(doc).encode()
    if draw(st.integers(0, 5)) == 5:
        text = draw(st.one_of(truncated(text), flipped(text)))
    files["scene.toml"] = text
    return files, "scene.toml"


def _named_files(doc):
    """(table, key) of every file path the document names."""
    out = []
    for where, keys in KEYS.items():
        try:
            table = _table(doc, where)
        except (KeyError, IndexError, TypeError):
            continue
        if isinstance(table, dict):
            out += [(table, k) for k in keys if k in PATH_KEYS]
    return out
