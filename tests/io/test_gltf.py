"""glTF assets and OBJ + MTL: node transforms, materials, texture transforms, refused URIs,
and renders that match the same geometry given as PLY / OBJ."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from mixray.errors import InputError
from mixray.io.gltf import GLTF_TO_OBJECT, read_gltf
from mixray.render.materials import (
    DIELECTRIC_F0,
    MetallicRoughness,
    from_metallic_roughness,
    quantise_exponent,
    roughness_exponent,
)

from ..helpers import REPO, demo_file

BUNNY = os.path.join(REPO, "examples", "assets", "bunny_pmndrs.glb")  # third-party: examples/assets/ATTRIBUTION.md


def write_gltf(path, vertices, faces, *, uv=None, normals=None, nodes=None, material=None, texture=None, uri=None):
    """A one-mesh glTF (.glb if ``path`` says so): ``nodes`` are pygltflib Node keyword
    dicts (node 0 the scene root, the mesh on the node with ``mesh=0``); ``texture`` a PNG
    path embedded as the base colour texture; ``uri`` replaces the buffer with an external URI."""
    import pygltflib as g

    arrays = [np.asarray(vertices, np.float32), np.asarray(faces, np.uint32).ravel()]
    attrs = {"POSITION": 0}
    if normals is not None:
        attrs["NORMAL"] = len(arrays)
        arrays.append(np.asarray(normals, np.float32))
    if uv is not None:
        attrs["TEXCOORD_0"] = len(arrays)
        arrays.append(np.asarray(uv, np.float32))
    blob, views, accessors = b"", [], []
    for i, a in enumerate(arrays):
        data = a.tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data)))
        blob += data + b"\0" * (-len(data) % 4)
        kind = "SCALAR" if a.ndim == 1 else {2: "VEC2", 3: "VEC3"}[a.shape[1]]
        ctype = g.UNSIGNED_INT if a.dtype == np.uint32 else g.FLOAT
        extra = {"min": a.min(0).tolist(), "max": a.max(0).tolist()} if i == 0 else {}
        accessors.append(g.Accessor(bufferView=i, componentType=ctype, count=len(a), type=kind, **extra))
    images, textures = [], []
    if texture is not None:
        data = open(texture, "rb").read()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data)))
        blob += data + b"\0" * (-len(data) % 4)
        images.append(g.Image(bufferView=len(views) - 1, mimeType="image/png"))
        textures.append(g.Texture(source=0))
    prim = g.Primitive(attributes=g.Attributes(**attrs), indices=1, material=0 if material else None)
    doc = g.GLTF2(
        scene=0,
        scenes=[g.Scene(nodes=[0])],
        nodes=[g.Node(**n) for n in (nodes or [{"mesh": 0}])],
        meshes=[g.Mesh(name="m", primitives=[prim])],
        materials=[g.Material(**material)] if material else [],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob), uri=uri)],
        images=images,
        textures=textures,
    )
    if uri is None:
        doc.set_binary_blob(blob)
    doc.save(str(path))
    return doc


def pbr(base=(1, 1, 1, 1), metallic=0.0, roughness=1.0, texture=False, transform=None):
    info = None
    if texture:
        info = {"index": 0, "extensions": {"KHR_texture_transform": transform}} if transform else {"index": 0}
    return {
        "pbrMetallicRoughness": {
            "baseColorFactor": list(base),
            "metallicFactor": metallic,
            "roughnessFactor": roughness,
            "baseColorTexture": info,
        }
    }


TRIANGLE = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0.5]], np.float64)


def quaternion_matrix(axis, angle_rad):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle_rad).as_matrix()


def test_node_transforms_compose_root_down(tmp_path):
    """A TRS parent over a matrix child: vertices = GLTF_TO_OBJECT * parent * child * p."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_quat()  # x, y, z, w (glTF's order)
    parent = np.eye(4)
    parent[:3, :3] = Rotation.from_quat(q).as_matrix() * [2.0, 1.0, 0.5]
    parent[:3, 3] = [0.1, 0.2, 0.3]
    child = np.eye(4)
    child[:3, :3] = quaternion_matrix([0, 0, 1], 0.7)
    child[:3, 3] = [0.0, -1.0, 2.0]
    nodes = [
        {"translation": [0.1, 0.2, 0.3], "rotation": q.tolist(), "scale": [2.0, 1.0, 0.5], "children": [1]},
        {"matrix": child.T.ravel().tolist(), "mesh": 0},  # column-major
    ]
    write_gltf(tmp_path / "a.glb", TRIANGLE, [[0, 1, 2]], nodes=nodes)
    (part,) = read_gltf(str(tmp_path / "a.glb"))
    m = GLTF_TO_OBJECT @ parent @ child
    assert np.allclose(part.vertices, TRIANGLE @ m[:3, :3].T + m[:3, 3], atol=1e-6)
    assert part.faces.tolist() == [[0, 1, 2]]


def test_gltf_frame_maps_y_up_to_minus_y_and_front_to_the_camera(tmp_path):
    write_gltf(tmp_path / "a.gltf", [[0, 1, 0], [0, 0, 1], [1, 0, 0]], [[0, 1, 2]])
    (part,) = read_gltf(str(tmp_path / "a.gltf"))
    assert np.allclose(part.vertices, [[0, -1, 0], [0, 0, -1], [1, 0, 0]])


def test_texture_transform_is_applied_to_the_uvs(tmp_path):
    """KHR_texture_transform: uv' = offset + R(rotation) S uv, R = [[c, s], [-s, c]]
    (the extension's GLSL matrix T R S)."""
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    tex = tmp_path / "t.png"
    import imageio.v3 as iio

    iio.imwrite(tex, np.full((2, 2, 3), 128, np.uint8))
    transform = {"offset": [0.25, -0.5], "rotation": 0.4, "scale": [2.0, 3.0]}
    write_gltf(
        tmp_path / "a.glb", TRIANGLE, [[0, 1, 2]], uv=uv, material=pbr(texture=True, transform=transform), texture=tex
    )
    (part,) = read_gltf(str(tmp_path / "a.glb"))
    c, s = np.cos(0.4), np.sin(0.4)
    expected = np.stack([c * 2 * uv[:, 0] + s * 3 * uv[:, 1] + 0.25, -s * 2 * uv[:, 0] + c * 3 * uv[:, 1] - 0.5], 1)
    assert np.allclose(part.uv, expected, atol=1e-6)
    # The 8-bit grey 128 decoded from sRGB: 0.2158.
    assert np.allclose(part.pbr.base_texture, ((128 / 255 + 0.055) / 1.055) ** 2.4, atol=1e-6)


@pytest.mark.parametrize(
    "uri, message",
    [
        ("/etc/passwd", "refused"),
        ("../outside.bin", "refused"),
        ("http://example.com/a.bin", "refused"),
        ("file:///tmp/a.bin", "refused"),
        ("missing.bin", "file not found"),
    ],
)
def test_external_uris_outside_the_folder_are_refused(tmp_path, uri, message):
    write_gltf(tmp_path / "a.gltf", TRIANGLE, [[0, 1, 2]], uri=uri)
    with pytest.raises(InputError) as info:
        read_gltf(str(tmp_path / "a.gltf"))
    assert message in str(info.value) and "buffers[0].uri" in str(info.value)


def test_relative_external_buffer_is_read(tmp_path):
    doc = write_gltf(tmp_path / "a.gltf", TRIANGLE, [[0, 1, 2]], uri="data/a.bin")
    os.makedirs(tmp_path / "data")
    blob = np.asarray(TRIANGLE, np.float32).tobytes() + np.array([0, 1, 2], np.uint32).tobytes()
    (tmp_path / "data" / "a.bin").write_bytes(blob)
    assert doc.buffers[0].byteLength == len(blob)
    (part,) = read_gltf(str(tmp_path / "a.gltf"))
    assert np.allclose(part.vertices, TRIANGLE @ GLTF_TO_OBJECT[:3, :3].T)


def test_overrunning_accessor_names_the_accessor(tmp_path):
    doc = write_gltf(tmp_path / "a.glb", TRIANGLE, [[0, 1, 2]])
    doc.accessors[0].count = 1000
    doc.save(str(tmp_path / "b.glb"))
    with pytest.raises(InputError, match=r"accessors\[0\]"):
        read_gltf(str(tmp_path / "b.glb"))


def test_metallic_roughness_mapping_conserves_energy():
    """k_d + k_s <= 1 in every channel over a grid of base colours, metalness and roughness;
    rough surfaces are Lambertian with the base colour; exponents are powers of two."""
    rng = np.random.default_rng(0)
    for base, m, r in zip(rng.uniform(0, 1, (500, 3)), rng.uniform(0, 1, 500), rng.uniform(0, 1, 500)):
        mat = from_metallic_roughness(MetallicRoughness(tuple(base), None, m, r))
        total = np.asarray(mat.albedo) + np.asarray(mat.specular)
        assert np.all(total <= 1 + 1e-9)
        if roughness_exponent(r) < 4:
            assert mat.type == "diffuse" and np.allclose(mat.albedo, base)
        else:
            assert mat.type == "phong" and np.log2(mat.exponent) % 1 == 0
            assert np.allclose(mat.specular, DIELECTRIC_F0 * (1 - m) + m * base)
    assert roughness_exponent(0.5) == pytest.approx(30.0)  # alpha = 0.25: 2 / 0.0625 - 2
    assert quantise_exponent(30.0) == 32.0 and quantise_exponent(1e6) == 1024.0


def spot_arrays():
    """The demo's Spot (OBJ) as arrays: vertices, faces, uv with v = 0 at the top row."""
    import trimesh

    mesh = trimesh.load(demo_file("spot.obj"), process=False)
    uv = np.column_stack([mesh.visual.uv[:, 0], 1 - mesh.visual.uv[:, 1]])
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), uv


def spot_scene(tmp_path, name, mesh, material=""):
    """The demo scene with its object's mesh (and material table) replaced."""
    for f in ("rgb.png", "depth.png", "brown_photostudio_06_1k.hdr", "spot_texture.png", "spot.obj"):
        if not os.path.exists(tmp_path / f):
            shutil.copy(demo_file(f), tmp_path / f)
    text = open(demo_file("scene.toml")).read()
    head, _, _ = text.partition("[[object]]")
    obj = (
        f'[[object]]\nname = "spot"\nmesh = "{mesh}"\ntranslate = [-0.0638, 0.1452, 1.1578]\n'
        f"rotate = [-47.87, -45.06, -145.37]\nscale = 0.14\n{material}\n[render]\naa = 4\nsecondary = 4\nseed = 0\n"
    )
    path = tmp_path / name
    path.write_text(head + obj)
    return str(path)


def render(path):
    import mixray

    frame = mixray.Renderer(mixray.load_scene(path)).render(seed=0)
    return frame.composite, frame.layers.virtual_rgba[..., 3]


@pytest.mark.slow
def test_glb_under_node_transforms_renders_like_pretransformed_ply_and_textured_obj(tmp_path):
    """A textured .glb (rough dielectric: k_d = the texture) under a two-level node
    transform covers the pixels of the same triangles pre-transformed into a PLY, and
    shades like the demo's OBJ + texture: at the same seed the samples are the same, so
    the composites agree to float rounding (1e-3 of the signal), well inside one 16-spp
    frame's noise."""
    import mitsuba as mi

    vertices, faces, uv = spot_arrays()
    parent = np.eye(4)
    parent[:3, :3] = quaternion_matrix([1, 0, 0], np.pi) * 0.5  # undoes GLTF_TO_OBJECT, halves
    child = np.diag([2.0, 2.0, 2.0, 1.0])
    from scipy.spatial.transform import Rotation

    nodes = [
        {
            "rotation": Rotation.from_matrix(parent[:3, :3] / 0.5).as_quat().tolist(),
            "scale": [0.5] * 3,
            "children": [1],
        },
        {"matrix": child.T.ravel().tolist(), "mesh": 0},
    ]
    write_gltf(
        tmp_path / "spot.glb",
        vertices,
        faces,
        uv=uv,
        nodes=nodes,
        material=pbr(texture=True),
        texture=demo_file("spot_texture.png"),
    )
    m = GLTF_TO_OBJECT @ parent @ child  # = identity: the glb's Spot lands where the OBJ's does
    assert np.allclose(m, np.eye(4), atol=1e-6)
    ply = mi.Mesh("spot", len(vertices), len(faces), has_vertex_normals=False, has_vertex_texcoords=True)
    params = mi.traverse(ply)
    params["vertex_positions"] = mi.Float((vertices @ m[:3, :3].T + m[:3, 3]).astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
    params.update()
    ply.write_ply(str(tmp_path / "spot.ply"))
    textured = '[object.material]\ntype = "diffuse"\ntexture = "spot_texture.png"\n'
    glb_img, glb_alpha = render(spot_scene(tmp_path, "glb.toml", "spot.glb"))
    ply_img, ply_alpha = render(spot_scene(tmp_path, "ply.toml", "spot.ply", textured))
    obj_img, _ = render(spot_scene(tmp_path, "obj.toml", "spot.obj", textured))
    a, b = glb_alpha > 0.5, ply_alpha > 0.5
    assert a.sum() > 1000 and (a & b).sum() / (a | b).sum() >= 0.98
    scale = float(obj_img.mean())
    assert np.sqrt(np.mean((glb_img - ply_img) ** 2)) < 1e-3 * scale
    assert np.sqrt(np.mean((glb_img - obj_img) ** 2)) < 1e-3 * scale


@pytest.mark.slow
def test_third_party_bunny_glb_renders(tmp_path):
    """pmndrs' bunny (Blender exporter, one primitive, roughness 0.5: Phong n = 32, k_s = 0.04)
    renders on the desk: it covers pixels and every value is finite."""
    shutil.copy(BUNNY, tmp_path / "bunny.glb")
    parts = read_gltf(str(tmp_path / "bunny.glb"))
    mat = from_metallic_roughness(parts[0].pbr)
    assert mat.type == "phong" and mat.exponent == 32.0 and np.allclose(mat.specular, 0.04)
    image, alpha = render(spot_scene(tmp_path, "bunny.toml", "bunny.glb"))
    assert np.all(np.isfinite(image)) and (alpha > 0.5).sum() > 500


def test_obj_mtl_kd_and_map_kd_are_used(tmp_path):
    """An OBJ whose MTL gives one group Kd and the other map_Kd: two diffuse parts, the
    first with albedo Kd (linear), the second textured with the sRGB-decoded map times Kd;
    unused MTL keys are named in a warning."""
    import imageio.v3 as iio

    from mixray.render.virtual import mesh_parts

    iio.imwrite(tmp_path / "t.png", np.full((2, 2, 3), 200, np.uint8))
    (tmp_path / "a.mtl").write_text(
        "newmtl red\nKd 0.5 0.1 0.1\nKs 0.3 0.3 0.3\nNs 50\nnewmtl tex\nKd 1 1 0.5\nmap_Kd t.png\n"
    )
    (tmp_path / "a.obj").write_text(
        "mtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
        "usemtl red\nf 1/1 2/2 3/3\nusemtl tex\nf 2/2 4/4 3/3\n"
    )
    with pytest.warns(UserWarning, match="ks"):
        parts, own = mesh_parts(str(tmp_path / "a.obj"), np.eye(4))
    assert own
    by_name = {p.name: p.material for p in parts}
    assert np.allclose(by_name["red"].albedo, (0.5, 0.1, 0.1)) and by_name["red"].texture is None
    decoded = ((200 / 255 + 0.055) / 1.055) ** 2.4
    assert np.allclose(by_name["tex"].texture, np.array([1, 1, 0.5]) * decoded, atol=1e-6)


def test_primitive_material_override_in_the_scene_file(tmp_path):
    """``[[object.primitive]]`` replaces one part's material; a bad selector names its field."""
    import mixray

    write_gltf(tmp_path / "a.glb", TRIANGLE * 0.1, [[0, 1, 2]], material=pbr(base=(0.2, 0.4, 0.6, 1)))
    base = spot_scene(tmp_path, "s.toml", "a.glb")
    text = (
        open(base)
        .read()
        .replace(
            "[render]",
            "[[object.primitive]]\nindex = 0\n[object.primitive.material]\nalbedo = [0.9, 0.1, 0.1]\n\n[render]",
        )
    )
    (tmp_path / "o.toml").write_text(text)
    scene = mixray.load_scene(str(tmp_path / "o.toml"))
    assert scene.objects[0].materials[0].albedo == (0.9, 0.1, 0.1)
    assert mixray.load_scene(base).objects[0].materials[0].albedo == pytest.approx((0.2, 0.4, 0.6))
    (tmp_path / "bad.toml").write_text(text.replace("index = 0", "index = 3"))
    with pytest.raises(InputError, match=r"object\[0\]\.primitive\[0\]\.index"):
        mixray.load_scene(str(tmp_path / "bad.toml"))
