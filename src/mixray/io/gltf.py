"""glTF 2.0 assets (``.gltf`` + ``.bin`` + images, and ``.glb``) as triangle arrays with materials.

The container is parsed by pygltflib; accessors, node transforms and materials are read
here. Every triangle primitive of the default scene (``scene``, else scene 0, else every
root node) is returned with its node transforms (``matrix`` or TRS) composed from the root
down, then turned from glTF's frame (+y up, +z the asset's front, metres) into mixray's
object frame (``GLTF_TO_OBJECT``: up is -y, and the front faces -z, towards a camera at the
origin looking along +z): the object's ``rotate`` / ``scale`` / ``translate`` apply after. External
``uri``s must be relative paths inside the asset's folder; data URIs are size-capped.
Every error names the file and the JSON field.
"""

from __future__ import annotations

import base64
import io
import os
import urllib.parse
import warnings

import numpy as np

from ..errors import InputError
from ..render.materials import MetallicRoughness
from .images import srgb_to_linear
from .meshes import MAX_MESH_ELEMENTS, MeshPart

MAX_ASSET_BYTES = 1 << 30  # a .glb / .gltf / .bin / image file larger than this is refused
MAX_DATA_URI_BYTES = 64 << 20  # decoded size of one data: URI
MAX_TEXTURE_PIXELS = 1 << 24  # 16 Mpixel, checked from the image header before decoding

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_TRIANGLES, _STRIP, _FAN = 4, 5, 6
GLTF_TO_OBJECT = np.diag([1.0, -1.0, -1.0, 1.0])  # a half turn about x: y up -> -y, +z front -> -z


def _integer(value, fld: str, error, default=None, upper: int = MAX_ASSET_BYTES) -> int:
    """A JSON integer field in [0, upper] (``default`` where absent); else ``error(fld, ...)``."""
    if value is None and default is not None:
        return default
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= upper:
        raise error(fld, f"must be an integer in [0, {upper}], got {value!r}")
    return value


class _Asset:
    """A parsed glTF document with its buffers, answering accessor and image reads."""

    def __init__(self, path: str):
        import pygltflib

        self.path, self.folder = path, os.path.dirname(os.path.abspath(path))
        _check_size(path, "")
        container = "glb header / chunks" if path.lower().endswith(".glb") else "JSON"
        try:
            self.doc = pygltflib.GLTF2().load(path)
        except Exception as exc:
            raise InputError(path, container, f"cannot parse glTF: {exc}".splitlines()[0]) from exc
        if self.doc is None:
            raise InputError(path, container, "cannot parse glTF: not a glTF document")
        self._buffers: dict[int, bytes] = {}

    def error(self, fld: str, message: str) -> InputError:
        return InputError(self.path, fld, message)

    def item(self, kind: str, index, fld: str):
        items = getattr(self.doc, kind) or []
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(items):
            raise self.error(fld, f"refers to {kind}[{index}], but the asset has {len(items)}")
        return items[index]

    def uri_bytes(self, uri, fld: str) -> bytes:
        """Bytes of a data URI or of a relative file inside the asset's folder."""
        if not isinstance(uri, str) or not uri:
            raise self.error(fld, f"expected a URI string, got {uri!r}")
        if uri.startswith("data:"):
            header, _, payload = uri.partition(",")
            if len(payload) * 3 // 4 > MAX_DATA_URI_BYTES:
                raise self.error(fld, f"data URI larger than {MAX_DATA_URI_BYTES} bytes")
            try:
                return base64.b64decode(payload, validate=True) if header.endswith(";base64") else payload.encode()
            except ValueError as exc:
                raise self.error(fld, f"bad base64 data URI: {exc}") from exc
        parsed = urllib.parse.urlparse(uri)
        relative = urllib.parse.unquote(uri)
        if parsed.scheme or parsed.netloc or os.path.isabs(relative) or ".." in relative.replace("\\", "/").split("/"):
            raise self.error(fld, f"URI {uri!r} refused: only relative paths inside the asset's folder are read")
        file = os.path.realpath(os.path.join(self.folder, relative))
        if os.path.commonpath([file, os.path.realpath(self.folder)]) != os.path.realpath(self.folder):
            raise self.error(fld, f"URI {uri!r} refused: it leaves the asset's folder")
        if not os.path.isfile(file):
            raise InputError(file, fld, "file not found")
        _check_size(file, fld)
        with open(file, "rb") as fh:
            return fh.read()

    def buffer(self, index: int, fld: str) -> bytes:
        if index not in self._buffers:
            buf = self.item("buffers", index, fld)
            if buf.uri is None:
                data = self.doc.binary_blob() if index == 0 else None
                if data is None:
                    raise self.error(f"buffers[{index}].uri", "missing (only a .glb's first buffer may omit it)")
            else:
                data = self.uri_bytes(buf.uri, f"buffers[{index}].uri")
            declared = _integer(buf.byteLength, f"buffers[{index}].byteLength", self.error, len(data))
            if len(data) < declared:
                raise self.error(f"buffers[{index}].byteLength", f"declares {buf.byteLength} bytes, has {len(data)}")
            self._buffers[index] = bytes(data)
        return self._buffers[index]

    def view_bytes(self, index: int, fld: str) -> tuple[bytes, int | None]:
        """(bytes, byteStride) of a bufferView."""
        view = self.item("bufferViews", index, fld)
        data = self.buffer(view.buffer, f"bufferViews[{index}].buffer")
        start = _integer(view.byteOffset, f"bufferViews[{index}].byteOffset", self.error, 0)
        length = _integer(view.byteLength, f"bufferViews[{index}].byteLength", self.error)
        stride = _integer(view.byteStride, f"bufferViews[{index}].byteStride", self.error, 0, 252) or None
        if start + length > len(data):
            raise self.error(f"bufferViews[{index}]", f"bytes {start}..{start + length} outside the buffer")
        return data[start : start + length], stride

    def accessor(self, index, fld: str) -> np.ndarray:
        """An accessor's elements as an N x width array (float64 where normalised)."""
        acc = self.item("accessors", index, fld)
        where = f"accessors[{index}]"
        hashable = (int, str, type(None))
        dtype = _COMPONENTS.get(acc.componentType) if isinstance(acc.componentType, hashable) else None
        width = _WIDTH.get(acc.type) if isinstance(acc.type, hashable) else None
        if dtype is None or width is None:
            raise self.error(where, f"unsupported componentType {acc.componentType} / type {acc.type!r}")
        count = _integer(acc.count, f"{where}.count", self.error, upper=MAX_MESH_ELEMENTS)
        offset = _integer(acc.byteOffset, f"{where}.byteOffset", self.error, 0)
        out = np.zeros((count, width), dtype)
        if acc.bufferView is not None:
            data, stride = self.view_bytes(acc.bufferView, f"{where}.bufferView")
            out = self.strided(data, (offset, stride), dtype, (count, width), where)
        if acc.sparse is not None:
            sp = acc.sparse
            idx_data, _ = self.view_bytes(sp.indices.bufferView, f"{where}.sparse.indices.bufferView")
            val_data, _ = self.view_bytes(sp.values.bufferView, f"{where}.sparse.values.bufferView")
            idx_type = _COMPONENTS.get(sp.indices.componentType) if isinstance(sp.indices.componentType, int) else None
            if idx_type not in (np.uint8, np.uint16, np.uint32):
                raise self.error(f"{where}.sparse.indices.componentType", f"unsupported {sp.indices.componentType!r}")
            _integer(sp.count, f"{where}.sparse.count", self.error, upper=count)
            idx_offset = _integer(sp.indices.byteOffset, f"{where}.sparse.indices.byteOffset", self.error, 0)
            val_offset = _integer(sp.values.byteOffset, f"{where}.sparse.values.byteOffset", self.error, 0)
            idx = self.strided(idx_data, (idx_offset, None), idx_type, (sp.count, 1), f"{where}.sparse")
            vals = self.strided(val_data, (val_offset, None), dtype, (sp.count, width), f"{where}.sparse")
            if idx.size and idx.max() >= count:
                raise self.error(f"{where}.sparse.indices", f"index {int(idx.max())} >= count {count}")
            out = out.copy()
            out[idx.ravel().astype(np.int64)] = vals
        if acc.normalized and dtype != np.float32:
            return np.maximum(out.astype(np.float64) / np.iinfo(dtype).max, -1.0)
        return out

    def strided(self, data: bytes, offset_stride: tuple, dtype, shape: tuple, fld: str) -> np.ndarray:
        """``shape`` = (count, width) elements of ``dtype`` from ``data``, rows ``stride`` bytes apart."""
        (offset, stride), (count, width) = offset_stride, shape
        item = np.dtype(dtype).itemsize * width
        stride = stride or item
        if count == 0:
            return np.zeros((0, width), dtype)
        end = offset + stride * (count - 1) + item
        if offset < 0 or stride < item or end > len(data):
            raise self.error(
                fld, f"{count} elements of {item} bytes (stride {stride}, offset {offset}) overrun {len(data)} bytes"
            )
        rows = np.lib.stride_tricks.as_strided(
            np.frombuffer(data, np.uint8, count=end - offset, offset=offset), shape=(count, item), strides=(stride, 1)
        )
        return np.ascontiguousarray(rows).view(dtype).reshape(count, width)

    def image(self, index, fld: str, srgb: bool = True) -> np.ndarray:
        """An image (by ``images`` index) as H x W x 3 float32 in [0, 1], sRGB-decoded to linear
        unless ``srgb`` is False (data textures)."""
        from PIL import Image

        img = self.item("images", index, fld)
        if img.bufferView is not None:
            data, _ = self.view_bytes(img.bufferView, f"images[{index}].bufferView")
        else:
            data = self.uri_bytes(img.uri, f"images[{index}].uri")
        try:
            with Image.open(io.BytesIO(data)) as im:
                if im.width * im.height > MAX_TEXTURE_PIXELS:
                    raise self.error(f"images[{index}]", f"{im.width}x{im.height} exceeds {MAX_TEXTURE_PIXELS} pixels")
                rgb = np.asarray(im.convert("RGB"), np.float32) / 255.0
        except InputError:
            raise
        except Exception as exc:
            raise self.error(f"images[{index}]", f"cannot decode image: {exc}") from exc
        return srgb_to_linear(rgb) if srgb else rgb


def _check_size(path: str, fld: str) -> None:
    if os.path.getsize(path) > MAX_ASSET_BYTES:
        raise InputError(path, fld or None, f"file larger than {MAX_ASSET_BYTES} bytes")


def _node_matrix(node, error) -> np.ndarray:
    """A node's local transform: ``matrix`` (column-major) or T R S (rotation a unit quaternion x, y, z, w)."""
    if node.matrix is not None:
        m = np.asarray(node.matrix, np.float64)
        if m.shape != (16,) or not np.all(np.isfinite(m)):
            raise error("matrix", "expected 16 finite numbers")
        return m.reshape(4, 4).T
    t = np.asarray(node.translation if node.translation is not None else (0, 0, 0), np.float64)
    q = np.asarray(node.rotation if node.rotation is not None else (0, 0, 0, 1), np.float64)
    s = np.asarray(node.scale if node.scale is not None else (1, 1, 1), np.float64)
    if t.shape != (3,) or q.shape != (4,) or s.shape != (3,) or not np.all(np.isfinite(np.r_[t, q, s])):
        raise error("translation", "translation / rotation / scale must be 3 / 4 / 3 finite numbers")
    if abs(np.linalg.norm(q) - 1) > 1e-3:
        raise error("rotation", f"quaternion must be unit length, got norm {np.linalg.norm(q):.4g}")
    x, y, z, w = q / np.linalg.norm(q)
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = rot * s
    m[:3, 3] = t
    return m


def _mesh_nodes(asset: _Asset) -> list[tuple[int, np.ndarray]]:
    """(mesh index, object-from-mesh 4 x 4) of every node with a mesh under the default scene."""
    doc = asset.doc
    nodes = doc.nodes or []
    if doc.scenes:
        scene_index = doc.scene if doc.scene is not None else 0
        roots = list(asset.item("scenes", scene_index, "scene").nodes or [])
    else:
        children = {c for n in nodes for c in (n.children or [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    found, stack, seen = [], [(r, GLTF_TO_OBJECT, "scenes.nodes") for r in roots], set()
    while stack:
        index, parent, fld = stack.pop()
        node = asset.item("nodes", index, fld)
        if index in seen:
            raise asset.error(f"nodes[{index}]", "node graph has a cycle or a node with two parents")
        seen.add(index)
        world = parent @ _node_matrix(node, lambda k, msg, i=index: asset.error(f"nodes[{i}].{k}", msg))
        if node.mesh is not None:
            found.append((node.mesh, world))
        stack.extend((c, world, f"nodes[{index}].children") for c in (node.children or []))
    return found


def _texture_uv_transform(info, uv: np.ndarray, fld: str, asset: _Asset) -> np.ndarray:
    """UVs after KHR_texture_transform (offset, rotation, scale), if the texture info has it."""
    ext = (info.extensions or {}).get("KHR_texture_transform")
    if not ext:
        return uv
    try:
        off = np.asarray(ext.get("offset", (0, 0)), np.float64).reshape(2)
        rot = float(ext.get("rotation", 0.0))
        scale = np.asarray(ext.get("scale", (1, 1)), np.float64).reshape(2)
    except (TypeError, ValueError) as exc:
        raise asset.error(f"{fld}.extensions.KHR_texture_transform", f"bad offset / rotation / scale: {exc}") from exc
    c, s = np.cos(rot), np.sin(rot)
    m = np.array([[c, s], [-s, c]]) @ np.diag(scale)  # the extension's matrix: T R S
    return uv @ m.T + off


def _material(asset: _Asset, index, fld: str, uv: np.ndarray | None) -> tuple[MetallicRoughness, np.ndarray | None]:
    """The primitive's metallic-roughness (textures sampled as the tracer will) and its UVs."""
    if index is None:
        return MetallicRoughness(), uv
    mat = asset.item("materials", index, fld)
    where = f"materials[{index}].pbrMetallicRoughness"
    pbr = mat.pbrMetallicRoughness
    if pbr is None:
        return MetallicRoughness(), uv
    factor = np.asarray(pbr.baseColorFactor or (1, 1, 1, 1), np.float64)
    if factor.shape != (4,) or not np.all(np.isfinite(factor)):
        raise asset.error(f"{where}.baseColorFactor", "expected 4 finite numbers")
    metallic = 1.0 if pbr.metallicFactor is None else float(pbr.metallicFactor)
    roughness = 1.0 if pbr.roughnessFactor is None else float(pbr.roughnessFactor)
    if not (np.isfinite(metallic) and np.isfinite(roughness)):
        raise asset.error(where, "metallicFactor / roughnessFactor must be finite")
    texture = None
    if pbr.baseColorTexture is not None:
        info = pbr.baseColorTexture
        tex = asset.item("textures", info.index, f"{where}.baseColorTexture.index")
        if uv is None or (info.texCoord or 0) != 0:
            warnings.warn(
                f"{asset.path}: {where}.baseColorTexture needs TEXCOORD_0; the texture is ignored", stacklevel=2
            )
        elif tex.source is not None:
            texture = (asset.image(tex.source, f"textures[{info.index}].source") * factor[:3]).astype(np.float32)
            uv = _texture_uv_transform(info, uv, f"{where}.baseColorTexture", asset)
    if pbr.metallicRoughnessTexture is not None:
        info = pbr.metallicRoughnessTexture
        tex = asset.item("textures", info.index, f"{where}.metallicRoughnessTexture.index")
        if tex.source is not None:
            # Stored linear (no sRGB): G roughness, B metallic; one constant per primitive.
            mr = asset.image(tex.source, f"textures[{info.index}].source", srgb=False)
            roughness *= float(mr[..., 1].mean())
            metallic *= float(mr[..., 2].mean())
            warnings.warn(
                f"{asset.path}: {where}.metallicRoughnessTexture averaged to roughness {roughness:.3g}, "
                f"metallic {metallic:.3g} (one Phong lobe per primitive)",
                stacklevel=2,
            )
    return MetallicRoughness(tuple(factor[:3]), texture, metallic, roughness), uv


def _triangles(asset: _Asset, prim, count: int, fld: str) -> np.ndarray | None:
    """F x 3 vertex indices of a triangle / strip / fan primitive; None for points and lines."""
    mode = _TRIANGLES if prim.mode is None else prim.mode
    if mode not in (_TRIANGLES, _STRIP, _FAN):
        warnings.warn(f"{asset.path}: {fld}.mode {mode} (points / lines) skipped", stacklevel=2)
        return None
    idx = (
        np.arange(count, dtype=np.int64)
        if prim.indices is None
        else asset.accessor(prim.indices, f"{fld}.indices").ravel().astype(np.int64)
    )
    if idx.size and (idx.min() < 0 or idx.max() >= count):
        raise asset.error(f"{fld}.indices", f"vertex index {int(idx.max())} out of range (POSITION has {count})")
    if mode == _TRIANGLES:
        return idx[: idx.size // 3 * 3].reshape(-1, 3)
    k = np.arange(max(idx.size - 2, 0))
    if mode == _STRIP:  # every other triangle flipped to keep the winding
        return np.stack([idx[k], idx[k + 1 + k % 2], idx[k + 2 - k % 2]], axis=1)
    return np.stack([np.full(k.size, idx[0]), idx[k + 1], idx[k + 2]], axis=1)


def read_gltf(path: str) -> list[MeshPart]:
    """Every triangle primitive of the asset's default scene, in mixray's object frame (metres)."""
    asset = _Asset(path)
    parts = []
    for mesh_index, world in _mesh_nodes(asset):
        mesh = asset.item("meshes", mesh_index, "nodes.mesh")
        for p, prim in enumerate(mesh.primitives or []):
            fld = f"meshes[{mesh_index}].primitives[{p}]"
            attrs = prim.attributes
            if attrs is None or attrs.POSITION is None:
                raise asset.error(f"{fld}.attributes.POSITION", "missing")
            positions = asset.accessor(attrs.POSITION, f"{fld}.attributes.POSITION").astype(np.float64)
            if positions.shape[1] != 3 or not np.all(np.isfinite(positions)):
                raise asset.error(f"{fld}.attributes.POSITION", "expected finite VEC3 positions")
            faces = _triangles(asset, prim, len(positions), fld)
            if faces is None:
                continue
            normals = None
            if attrs.NORMAL is not None:
                normals = asset.accessor(attrs.NORMAL, f"{fld}.attributes.NORMAL").astype(np.float64)
                if normals.shape != positions.shape or not np.all(np.isfinite(normals)):
                    raise asset.error(f"{fld}.attributes.NORMAL", "expected one finite VEC3 per position")
            uv = None
            if attrs.TEXCOORD_0 is not None:
                uv = asset.accessor(attrs.TEXCOORD_0, f"{fld}.attributes.TEXCOORD_0").astype(np.float64)
                if uv.shape != (len(positions), 2) or not np.all(np.isfinite(uv)):
                    raise asset.error(f"{fld}.attributes.TEXCOORD_0", "expected one finite VEC2 per position")
            pbr, uv = _material(asset, prim.material, f"{fld}.material", uv)
            linear = world[:3, :3]
            if normals is not None:
                normals = normals @ np.linalg.inv(linear)  # the inverse transpose, applied to rows
            parts.append(
                MeshPart(
                    name=f"{mesh.name or f'mesh{mesh_index}'}[{p}]",
                    vertices=positions @ linear.T + world[:3, 3],
                    faces=faces.astype(np.uint32),
                    normals=normals,
                    uv=uv,
                    pbr=pbr,
                    flips_winding=bool(np.linalg.det(linear) < 0),
                )
            )
    return parts
