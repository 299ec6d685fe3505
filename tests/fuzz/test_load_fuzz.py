"""Parse and load under hostile inputs: one strategy and one property per format. Every
case loads, or ends in an InputError whose message is one line naming the file (and the
field or offset): never another exception."""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mixray
from mixray.render.capture import load_color, load_depth
from mixray.render.environment import load_environment
from mixray.sequence.loaders import read_camera_file

from .cases import CaseFolder, check_case
from .conftest import cases
from .files import SIZES, base_files, base_scene, record3d, toml_document, tum_folder, zipped
from .layouts import gltf_json, obj_with_mtl, open3d_folder, scannet_folder
from .mutations import finite, hostile_value, mutated, text_lines_mutated
from .scenes import scene_case


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return CaseFolder(str(tmp_path_factory.mktemp("fuzz")))


def file_case(names):
    """(name, bytes): one of the base files ``names``, mutated."""
    files = base_files(SIZES[0])
    return st.sampled_from(names).flatmap(lambda n: mutated(files[n], os.path.splitext(n)[1]).map(lambda b: (n, b)))


@settings(max_examples=cases(250))
@given(case=file_case(["rgb.png", "rgb.jpg", "rgb.exr"]))
def test_color_image(folder, case):
    name, data = case
    path = os.path.join(folder.fresh({name: data}), name)
    check_case("color", lambda: load_color(path))


@settings(max_examples=cases(200))
@given(case=file_case(["depth.png", "depth.exr", "depth_zero.png"]))
def test_depth_image(folder, case):
    name, data = case
    path = os.path.join(folder.fresh({name: data}), name)
    check_case("depth", lambda: load_depth(path, 5000.0))


@settings(max_examples=cases(250))
@given(case=file_case(["env.hdr", "env.exr", "env_ldr.png", "env_black.hdr"]))
def test_environment_map(folder, case):
    name, data = case
    path = os.path.join(folder.fresh({name: data}), name)
    check_case("environment", lambda: load_environment(path))


@settings(max_examples=cases(700))
@given(case=scene_case())
def test_scene_file(folder, case):
    """The whole scene: TOML values, every file it names (meshes included), their variants."""
    files, scene = case
    path = os.path.join(folder.fresh(files), scene)
    check_case("scene", lambda: mixray.load_scene(path))


MESHES = ["tetra.ply", "tetra_bin.ply", "tetra.obj", "zero_area.ply", "zero_area.obj", "nan.ply", "tetra.glb"]


@settings(max_examples=cases(300))
@given(
    mesh=st.sampled_from(MESHES).flatmap(
        lambda n: mutated(base_files()[n], os.path.splitext(n)[1]).map(lambda b: (n, b))
    )
)
def test_mesh_in_scene(folder, mesh):
    """PLY, OBJ and glTF files, loaded as a scene's object (the scene itself valid)."""
    name, data = mesh
    doc = base_scene()
    doc["object"][0]["mesh"] = name
    files = {**base_files(), name: data, "scene.toml": toml_document(doc).encode()}
    path = os.path.join(folder.fresh(files), "scene.toml")
    check_case("mesh", lambda: mixray.load_scene(path), needs_field=False)  # io/gltf.py: parse errors name no field


LISTS = ["rgb.txt", "depth.txt", "groundtruth.txt", "camera.txt", "associations.txt"]


@st.composite
def tum_case(draw):
    """A TUM folder (with or without associations.txt) with one list file mutated."""
    files = tum_folder()
    if draw(st.booleans()):
        del files["associations.txt"]
    name = draw(st.sampled_from([n for n in LISTS if n in files]))
    files[name] = draw(text_lines_mutated(files[name].decode()))
    return files


@settings(max_examples=cases(300))
@given(files=tum_case())
def test_tum_sequence(folder, files):
    """TUM lists and camera.txt, read as a scene's [sequence]: the lists' errors name the
    file and, where a line is at fault, the line."""
    doc = base_scene()
    del doc["capture"]
    doc["sequence"] = {"path": "seq", "frames": "0:2"}
    tree = {**{f"seq/{k}": v for k, v in files.items()}, **base_files(), "scene.toml": toml_document(doc).encode()}
    path = os.path.join(folder.fresh(tree), "scene.toml")
    check_case("tum", lambda: mixray.load_scene(path), needs_field=False)


@settings(max_examples=cases(100))
@given(data=st.deferred(lambda: text_lines_mutated(tum_folder()["camera.txt"].decode())))
def test_camera_file(folder, data):
    """camera.txt alone: intrinsics and depth_scale lines."""
    path = os.path.join(folder.fresh({"camera.txt": data}), "camera.txt")
    check_case("camera.txt", lambda: read_camera_file(path), needs_field=False)


@st.composite
def record3d_case(draw):
    """A .r3d with one metadata value replaced by a hostile one, or one member's bytes
    mutated, or the archive's bytes mutated."""
    import json

    members = record3d()
    kind = draw(st.sampled_from(["metadata", "member", "archive"]))
    if kind == "metadata":
        meta = json.loads(members["metadata"])
        key = draw(st.sampled_from([*sorted(meta), "frameTimestamps"]))
        meta[key] = draw(st.one_of(hostile_value, st.lists(st.one_of(finite, st.floats()), max_size=12)))
        members["metadata"] = json.dumps(meta).encode()
    elif kind == "member":
        name = draw(st.sampled_from(sorted(members)))
        members[name] = draw(mutated(members[name], ""))
    data = zipped(members)
    return data if kind != "archive" else draw(mutated(data, ""))


@settings(max_examples=cases(100))
@given(data=record3d_case())
def test_record3d_capture(folder, data):
    """Record3D (.r3d) metadata, JPEG and LZFSE depth members, read as a scene's [sequence]."""
    doc = base_scene()
    del doc["capture"]
    doc["sequence"] = {"path": "scan.r3d", "fusion": False}
    tree = {**base_files(), "scan.r3d": data, "scene.toml": toml_document(doc).encode()}
    path = os.path.join(folder.fresh(tree), "scene.toml")
    check_case("record3d", lambda: mixray.load_scene(path), needs_field=False)  # a broken zip is the whole file


def one_file_mutated(files: dict[str, bytes]):
    """``files`` with one of them (drawn) mutated as its extension suggests."""
    return st.sampled_from(sorted(files)).flatmap(
        lambda n: mutated(files[n], os.path.splitext(n)[1]).map(lambda b: {**files, n: b})
    )


def scene_with_object(mesh: str, files: dict[str, bytes]) -> dict[str, bytes]:
    doc = base_scene()
    doc["object"][0]["mesh"] = mesh
    doc["object"][0].pop("material", None)  # the asset's own materials
    return {**base_files(), **files, "scene.toml": toml_document(doc).encode()}


@settings(max_examples=cases(150))
@given(files=one_file_mutated(obj_with_mtl()))
def test_obj_with_mtl_in_scene(folder, files):
    """An OBJ naming its MTL and a map_Kd texture, one of the three mutated."""
    path = os.path.join(folder.fresh(scene_with_object("tetra_mtl.obj", files)), "scene.toml")
    check_case("obj+mtl", lambda: mixray.load_scene(path), needs_field=False)  # a broken OBJ is the whole file


@st.composite
def gltf_case(draw):
    """tetra.gltf with one JSON value replaced by a hostile one, or its text or .bin mutated."""
    import json

    files = gltf_json()
    kind = draw(st.sampled_from(["value", "bytes"]))
    if kind == "bytes":
        return draw(one_file_mutated(files))
    doc = json.loads(files["tetra.gltf"])
    path = draw(
        st.sampled_from(
            [
                ("accessors", 0, "count"),
                ("accessors", 1, "componentType"),
                ("bufferViews", 1, "byteOffset"),
                ("buffers", 0, "uri"),
                ("nodes", 0, "translation"),
                ("meshes", 0, "primitives"),
                ("materials", 0, "pbrMetallicRoughness"),
                ("scene",),
            ]
        )
    )
    target = doc
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = draw(st.one_of(hostile_value, st.lists(st.one_of(finite, st.floats()), max_size=5)))
    return {**files, "tetra.gltf": json.dumps(doc, allow_nan=True).encode()}


@settings(max_examples=cases(200))
@given(files=gltf_case())
def test_gltf_json_in_scene(folder, files):
    """A .gltf (JSON) with an external .bin, read as a scene's object."""
    path = os.path.join(folder.fresh(scene_with_object("tetra.gltf", files)), "scene.toml")
    check_case("gltf", lambda: mixray.load_scene(path))


@settings(max_examples=cases(150))
@given(
    case=st.sampled_from(["open3d", "scannet"]).flatmap(
        lambda layout: one_file_mutated(open3d_folder() if layout == "open3d" else scannet_folder()).map(
            lambda files: (layout, files)
        )
    )
)
def test_open3d_and_scannet_captures(folder, case):
    """The Open3D and ScanNet layouts, one of their files mutated, read as a scene's [sequence]."""
    layout, files = case
    doc = base_scene()
    del doc["capture"]
    doc["sequence"] = {"path": "cap", "layout": layout, "fusion": False}
    tree = {**{f"cap/{k}": v for k, v in files.items()}, **base_files(), "scene.toml": toml_document(doc).encode()}
    path = os.path.join(folder.fresh(tree), "scene.toml")
    check_case(layout, lambda: mixray.load_scene(path), needs_field=False)  # an unreadable file is the whole file
