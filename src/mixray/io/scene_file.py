"""Scene files (TOML): parsing and validation, before any rendering work starts.

Every error names the file and the field (``InputError``). Relative paths resolve against
the scene file's folder. docs/scene-format.md describes the format.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, replace

import numpy as np

from .. import backend
from ..errors import InputError
from ..render.camera import Intrinsics, pose_to_matrix
from ..render.capture import Capture, load_color, load_depth
from ..render.culling import CullSettings
from ..render.environment import Environment, load_environment, up_yaw_matrix
from ..render.lens import undistort, validate_distortion
from ..render.materials import Material
from ..render.realgeometry import REAL_GEOMETRY_MODES, GeometrySettings
from ..render.realworld import MarchSettings
from ..render.resample import DEFAULT_MAX_PIXELS, fit_capture
from ..render.tracer import TraceSettings
from ..render.virtual import Placement, VirtualObject, load_shapes, mesh_parts
from ..sequence.fusion import FusionSettings
from ..sequence.layouts import LAYOUTS, FrameSource, detect_layout, open_layout
from ..sequence.loaders import (
    TUM_DISTORTION,
    TUM_INTRINSICS,
    ImagePairSource,
    SequenceFrame,
    load_folder_sequence,
    load_tum_sequence,
    parse_frame_range,
    read_camera_distortion,
    read_camera_file,
)

SCHEMA = {
    "": {"capture", "sequence", "envmap", "object", "render"},
    "capture": {"color", "depth", "depth_scale", "intrinsics", "pose", "exposure", "distortion"},
    "sequence": {
        "path",
        "layout",
        "frames",
        "intrinsics",
        "distortion",
        "depth_scale",
        "exposure",
        "fusion",
        "voxel_size",
        "max_dt",
    },
    "envmap": {"path", "rotation", "up", "yaw", "scale"},
    "object": {"mesh", "translate", "rotate", "scale", "material", "name", "primitive", "keyframe"},
    "keyframe": {"frame", "translate", "rotate", "scale"},
    "primitive": {"index", "name", "material"},
    "material": {"type", "albedo", "texture", "exponent", "specular"},
    "render": {
        "aa",
        "secondary",
        "seed",
        "ss_steps",
        "ss_growth",
        "ss_thickness",
        "ss_start",
        "real_geometry",
        "extend_planes",
        "max_pixels",
        "cull",
        "cull_tolerance",
        "shadowed_bounce",
        "virtual_hit_bounce",
    },
}


MAX_SAMPLES = 4096  # [render] aa x secondary a pixel: a reference render; a tile of 4 rows stays in memory
MAX_MARCH_STEPS = 256  # [render] ss_steps: growth 1.01^256 covers 13x the start distance


@dataclass
class Sequence:
    """The frames a scene file selects from an RGB-D capture layout (see ``[sequence]``)."""

    folder: str  # the sequence's folder (or .r3d file)
    frames: list[SequenceFrame]  # the selected range, in order
    numbers: list[int]  # each frame's index in the whole sequence
    source: FrameSource  # the layout's reader (sequence.layouts)
    exposure: float | None  # None: estimated once, on the first selected frame
    fusion: FusionSettings | None  # None: single-frame maps
    max_pixels: int | None = DEFAULT_MAX_PIXELS  # [render] max_pixels; None: native size
    layout: str = "tum"

    def capture(self, i: int) -> Capture:
        """Load and validate frame ``i`` of the selection (pinhole, at most ``max_pixels``)."""
        return replace(self.source.capture(self.numbers[i], self.max_pixels), exposure=self.exposure)


@dataclass
class Scene:
    capture: Capture  # a sequence's first selected frame
    environment: Environment
    objects: list[VirtualObject]
    trace: TraceSettings = field(default_factory=TraceSettings)
    march: MarchSettings = field(default_factory=MarchSettings)
    path: str | None = None
    sequence: Sequence | None = None
    geometry: GeometrySettings = field(default_factory=GeometrySettings)
    cull: CullSettings = field(default_factory=CullSettings)


class _Fields:
    """Typed access to one TOML table with file/field-naming errors."""

    def __init__(self, file: str, prefix: str, table: dict, schema: str):
        if not isinstance(table, dict):
            raise InputError(file, prefix, "must be a table")
        unknown = sorted(set(table) - SCHEMA[schema])
        if unknown:
            raise InputError(
                file,
                f"{prefix}.{unknown[0]}" if prefix else unknown[0],
                f"unknown key; allowed here: {sorted(SCHEMA[schema])}",
            )
        self.file, self.prefix, self.table = file, prefix, table

    def name(self, key):
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key, message):
        return InputError(self.file, self.name(key), message)

    def has(self, key):
        return key in self.table

    def number(self, key, default=None, positive=False, integer=False, minimum=None, maximum=None):
        if key not in self.table:
            if default is None:
                raise self.error(key, "missing")
            return default
        v = self.table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"expected a finite number, got {v!r}")
        if integer and int(v) != v:
            raise self.error(key, f"expected an integer, got {v!r}")
        if positive and v <= 0:
            raise self.error(key, f"must be positive, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"must be >= {minimum}, got {v!r}")
        if maximum is not None and v > maximum:
            raise self.error(key, f"must be <= {maximum}, got {v!r}")
        return int(v) if integer else float(v)

    def vector(self, key, length, default=None):
        if key not in self.table:
            if default is None:
                raise self.error(key, "missing")
            return tuple(default)
        v = self.table[key]
        if (
            not isinstance(v, list)
            or len(v) != length
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        ):
            raise self.error(key, f"expected a list of {length} numbers, got {v!r}")
        if not all(math.isfinite(x) for x in v):
            raise self.error(key, f"values must be finite, got {v!r}")
        return tuple(float(x) for x in v)

    def path(self, key, base):
        if key not in self.table:
            raise self.error(key, "missing")
        v = self.table[key]
        if not isinstance(v, str) or not v:
            raise self.error(key, f"expected a file path, got {v!r}")
        p = v if os.path.isabs(v) else os.path.join(base, v)
        if not os.path.isfile(p):
            raise InputError(p, self.name(key), "file not found")
        return os.path.normpath(p)


def _capture(f: _Fields, base: str, max_pixels: int) -> Capture:
    color_path, depth_path = f.path("color", base), f.path("depth", base)
    intr = f.vector("intrinsics", 4)
    intrinsics = Intrinsics(*intr)
    intrinsics.validate(f.file, f.name("intrinsics"))
    exposure = _exposure(f)
    distortion = _distortion(f, None)
    pose = np.eye(4)
    if f.has("pose"):
        try:
            pose = pose_to_matrix(f.vector("pose", 7))
        except ValueError as exc:
            raise f.error("pose", str(exc)) from exc
    capture = Capture(
        color=load_color(color_path),
        depth_m=load_depth(depth_path, f.number("depth_scale", 5000.0, positive=True)),
        intrinsics=intrinsics,
        cam_to_world=pose,
        exposure=exposure,
        color_path=color_path,
        depth_path=depth_path,
    )
    capture.validate(f.file)
    return fit_capture(undistort(capture, distortion), max_pixels)


def _exposure(f: _Fields) -> float | None:
    return None if f.table.get("exposure", 1.0) == "auto" else f.number("exposure", 1.0, positive=True)


def _distortion(f: _Fields, default: tuple | None) -> tuple | None:
    """``distortion``: OpenCV ``[k1, k2, p1, p2, k3]``, a preset name or ``"none"``; else ``default``."""
    value = f.table.get("distortion")
    if value is None:
        return default
    if isinstance(value, str):
        if value != "none" and value not in TUM_DISTORTION:
            raise f.error("distortion", f"unknown preset {value!r}; presets: {sorted(TUM_DISTORTION)} or 'none'")
        return None if value == "none" else TUM_DISTORTION[value]
    return validate_distortion(f.vector("distortion", 5), f.file, f.name("distortion"))


def _image_pair_source(f: _Fields, folder: str, layout: str) -> ImagePairSource:
    """A TUM or plain folder: intrinsics and distortion from a preset, a list, or camera.txt."""
    if not os.path.isdir(folder):
        raise InputError(folder, f.name("path"), "sequence folder not found")
    max_dt = f.number("max_dt", 0.02, positive=True)
    frames = load_tum_sequence(folder, max_dt) if layout == "tum" else load_folder_sequence(folder)
    camera_file = os.path.join(folder, "camera.txt")
    intrinsics, depth_scale, distortion = None, None, None
    if os.path.isfile(camera_file):
        (intrinsics, depth_scale), distortion = read_camera_file(camera_file), read_camera_distortion(camera_file)
    value = f.table.get("intrinsics")
    if isinstance(value, str):
        if value not in TUM_INTRINSICS:
            raise f.error("intrinsics", f"unknown preset {value!r}; presets: {sorted(TUM_INTRINSICS)}")
        intrinsics, distortion = TUM_INTRINSICS[value], TUM_DISTORTION[value]
    elif value is not None:
        intrinsics, distortion = Intrinsics(*f.vector("intrinsics", 4)), None
        intrinsics.validate(f.file, f.name("intrinsics"))
    if intrinsics is None:
        raise f.error(
            "intrinsics",
            f"missing: give a preset {sorted(TUM_INTRINSICS)}, [fx, fy, cx, cy], or put a camera.txt in {folder}",
        )
    depth_scale = f.number("depth_scale", depth_scale or 5000.0, positive=True)
    return ImagePairSource(frames, intrinsics, depth_scale, _distortion(f, distortion))


def _sequence(f: _Fields, base: str, max_pixels: int) -> Sequence:
    if not f.has("path") or not isinstance(f.table["path"], str):
        raise f.error("path", "missing: the sequence folder or .r3d file")
    folder = os.path.normpath(os.path.join(base, f.table["path"]))
    if not os.path.exists(folder):
        raise InputError(folder, f.name("path"), "not found")
    layout = f.table.get("layout", detect_layout(folder))
    if layout not in LAYOUTS:
        raise f.error("layout", f"expected one of {list(LAYOUTS)}, got {layout!r}")
    if layout in ("tum", "folder"):
        source = _image_pair_source(f, folder, layout)
    else:
        own = ("intrinsics", "max_dt", "depth_scale") if layout == "record3d" else ("intrinsics", "max_dt")
        for key in own + (("distortion",) if layout != "open3d" else ()):
            if f.has(key):
                raise f.error(
                    key, f"not used with layout {layout!r}: it carries its own calibration (docs/captures.md)"
                )
        scale = f.number("depth_scale", 1.0, positive=True) if f.has("depth_scale") else None
        source = open_layout(layout, folder, scale)
        if layout == "open3d":
            source.distortion = _distortion(f, None)
    frames = source.frames
    numbers = list(parse_frame_range(f.table.get("frames", ":"), len(frames), f.file, f.name("frames")))
    selected = [frames[i] for i in numbers]
    if len(selected) > 1 and any(fr.cam_to_world is None for fr in selected):
        missing = next(n for n, fr in zip(numbers, selected) if fr.cam_to_world is None)
        raise f.error("path", f"{folder}: frame {missing} has no pose, and a multi-frame range needs poses")
    for fr in selected:
        if fr.cam_to_world is None:
            fr.cam_to_world = np.eye(4)
    fusion = f.table.get("fusion", True)
    if not isinstance(fusion, bool):
        raise f.error("fusion", f"expected true or false, got {fusion!r}")
    settings = (
        FusionSettings(voxel_size_m=f.number("voxel_size", FusionSettings.voxel_size_m, positive=True))
        if fusion
        else None
    )
    return Sequence(folder, selected, numbers, source, _exposure(f), settings, max_pixels, layout)


def _environment(f: _Fields, base: str) -> Environment:
    if f.has("up") and f.has("rotation"):
        raise f.error("up", "give either 'rotation' (Euler angles) or 'up' (+ 'yaw'), not both")
    if f.has("yaw") and not f.has("up"):
        raise f.error("yaw", "'yaw' turns the map about 'up': give 'up' too")
    if f.has("up"):
        up = f.vector("up", 3)
        if np.linalg.norm(up) < 1e-9:
            raise f.error("up", "must be a non-zero vector")
        rotation = up_yaw_matrix(up, f.number("yaw", 0.0))
    else:
        rotation = f.vector("rotation", 3, (0, 0, 0))
    return load_environment(f.path("path", base), rotation, f.number("scale", 1.0, positive=True))


def _material(f: _Fields, base: str) -> Material:
    mtype = f.table.get("type", "diffuse")
    if mtype not in ("diffuse", "phong"):
        raise f.error("type", f"unknown material type {mtype!r}: use 'diffuse' or 'phong'")
    m = Material(type=mtype)
    if f.has("texture"):
        m.texture = f.path("texture", base)
    m.albedo = f.vector("albedo", 3, default=m.albedo)
    if any(not 0 <= a <= 1 for a in m.albedo):
        raise f.error("albedo", f"albedo must lie in [0, 1], got {m.albedo}")
    if mtype == "phong":
        m.exponent = f.number("exponent", m.exponent, positive=True)
        m.specular = f.vector("specular", 3, default=(0.5, 0.5, 0.5))
        if any(s < 0 for s in m.specular) or max(m.albedo) + max(m.specular) > 1 + 1e-6:
            raise f.error("specular", f"need specular >= 0 and albedo + specular <= 1 (energy), got {m.specular}")
    elif f.has("exponent") or f.has("specular"):
        raise f.error("exponent" if f.has("exponent") else "specular", "only 'phong' materials take exponent/specular")
    return m


def _object(f: _Fields, base: str) -> VirtualObject:
    path = f.path("mesh", base)
    scale = f.table.get("scale", 1.0)
    scale = f.vector("scale", 3) if isinstance(scale, list) else f.number("scale", 1.0, positive=True)
    placement = Placement(f.vector("translate", 3, (0, 0, 0)), f.vector("rotate", 3, (0, 0, 0)), scale)
    label = f.table.get("name", f.prefix)
    if not isinstance(label, str):
        raise f.error("name", f"expected a string, got {label!r}")
    parts, own_materials = mesh_parts(path, placement.matrix(), f.name("mesh"))
    if f.has("material") or not own_materials:
        mat = _material(_Fields(f.file, f"{f.prefix}.material", f.table.get("material", {}), "material"), base)
        for part in parts:
            part.material = mat
    overrides = f.table.get("primitive", [])
    if not isinstance(overrides, list):
        raise f.error("primitive", "use [[object.primitive]] tables")
    for k, table in enumerate(overrides):
        _primitive_override(_Fields(f.file, f"{f.prefix}.primitive[{k}]", table, "primitive"), base, parts)
    obj = VirtualObject(parts, name=f.prefix, source=f.file, label=label, placement=placement, mesh=path)
    obj.keyframes = _keyframes(f, placement)
    load_shapes(obj)  # empty / unreadable meshes fail now, before rendering
    return obj


def _keyframes(f: _Fields, base: Placement) -> tuple:
    """``[[object.keyframe]]``: (frame, Placement) in frame order, each key the object's own
    placement where the keyframe leaves it out."""
    tables = f.table.get("keyframe", [])
    if not isinstance(tables, list):
        raise f.error("keyframe", "use [[object.keyframe]] tables")
    keys = {}
    for k, table in enumerate(tables):
        kf = _Fields(f.file, f"{f.prefix}.keyframe[{k}]", table, "keyframe")
        frame = kf.number("frame", integer=True, minimum=0)
        if frame in keys:
            raise kf.error("frame", f"frame {frame} has two keyframes")
        scale = kf.table.get("scale", base.scale)
        scale = kf.vector("scale", 3) if isinstance(scale, list) else kf.number("scale", base.scale, positive=True)
        keys[frame] = Placement(kf.vector("translate", 3, base.translate), kf.vector("rotate", 3, base.rotate), scale)
    return tuple(sorted(keys.items()))


def parse_material(table: dict, file: str, prefix: str, base: str) -> Material:
    """A material table (``[object.material]``'s keys) checked as the scene file's, errors
    naming ``file`` and ``prefix``; relative paths resolve against ``base``."""
    return _material(_Fields(file, prefix, table, "material"), base)


def parse_object(table: dict, file: str, index: int, base: str) -> VirtualObject:
    """An ``[[object]]`` table at position ``index`` built as loading the scene file builds
    it (its mesh loaded), errors naming ``file`` and ``object[index]``."""
    return _object(_Fields(file, f"object[{index}]", table, "object"), base)


def _primitive_override(f: _Fields, base: str, parts: list) -> None:
    """``[[object.primitive]]``: the material of one part, chosen by ``index`` or ``name``."""
    if f.has("index") == f.has("name"):
        raise f.error("index", "give exactly one of 'index' (the primitive's position) or 'name'")
    if f.has("index"):
        i = f.number("index", integer=True, minimum=0)
        if i >= len(parts):
            raise f.error("index", f"the mesh has {len(parts)} primitive(s): 0..{len(parts) - 1}")
        chosen = parts[i]
    else:
        matches = [p for p in parts if p.name == f.table["name"]]
        if not matches:
            raise f.error("name", f"no primitive named {f.table['name']!r}; primitives: {[p.name for p in parts]}")
        chosen = matches[0]
    if not f.has("material"):
        raise f.error("material", "missing: the primitive's [object.primitive.material] table")
    chosen.material = _material(_Fields(f.file, f.name("material"), f.table["material"], "material"), base)


def _read_toml(path: str) -> tuple[dict, str]:
    """(document, folder) of a scene file; unknown top-level keys rejected."""
    backend.ensure_variant()
    if not os.path.isfile(path):
        raise InputError(path, None, "scene file not found")
    try:
        with open(path, "rb") as fh:
            doc = tomllib.loads(fh.read().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise InputError(path, f"byte {exc.start}", "not UTF-8 text") from exc
    except RecursionError as exc:
        raise InputError(path, "TOML", "arrays or tables nested too deep") from exc
    except tomllib.TOMLDecodeError as exc:
        message, _, where = str(exc).partition(" (at ")  # "... (at line 3, column 5)"
        raise InputError(path, where.rstrip(")") or "TOML", f"invalid TOML: {message}") from exc
    _Fields(path, "", doc, "")
    if "envmap" not in doc:
        raise InputError(path, "envmap", "missing table")
    return doc, os.path.dirname(os.path.abspath(path))


def _environment_and_objects(path: str, doc: dict, base: str) -> tuple[Environment, list[VirtualObject]]:
    environment = _environment(_Fields(path, "envmap", doc["envmap"], "envmap"), base)
    objects_doc = doc.get("object", [])
    if not isinstance(objects_doc, list):
        raise InputError(path, "object", "use [[object]] tables")
    return environment, [parse_object(o, path, i, base) for i, o in enumerate(objects_doc)]


def load_scene_parts(path: str | os.PathLike) -> tuple[Environment, list[VirtualObject]]:
    """The environment and virtual objects of a scene file, without its capture (for
    building a capture: ``eval.groundtruth.build``)."""
    path = os.fspath(path)
    doc, base = _read_toml(path)
    return _environment_and_objects(path, doc, base)


def load_scene(path: str | os.PathLike) -> Scene:
    """Parse and validate a scene file; loads every input it names."""
    path = os.fspath(path)
    doc, base = _read_toml(path)
    if ("capture" in doc) == ("sequence" in doc):
        raise InputError(path, "capture", "give exactly one of [capture] (one RGB-D image) or [sequence]")
    r = _Fields(path, "render", doc.get("render", {}), "render")
    max_pixels = r.number("max_pixels", DEFAULT_MAX_PIXELS, integer=True, minimum=1)
    sequence = None
    if "sequence" in doc:
        sequence = _sequence(_Fields(path, "sequence", doc["sequence"], "sequence"), base, max_pixels)
        capture = sequence.capture(0)
    else:
        capture = _capture(_Fields(path, "capture", doc["capture"], "capture"), base, max_pixels)
    environment, objects = _environment_and_objects(path, doc, base)
    trace = TraceSettings(
        aa=r.number("aa", 4, integer=True, minimum=1, maximum=MAX_SAMPLES),
        secondary=r.number("secondary", 4, integer=True, minimum=1, maximum=MAX_SAMPLES),
        seed=r.number("seed", 0, integer=True, minimum=0, maximum=2**63 - 1),
        shadowed_bounce=r.table.get("shadowed_bounce", TraceSettings.shadowed_bounce),
        virtual_hit_bounce=r.table.get("virtual_hit_bounce", TraceSettings.virtual_hit_bounce),
    )
    for key in ("shadowed_bounce", "virtual_hit_bounce"):
        if not isinstance(getattr(trace, key), bool):
            raise r.error(key, f"expected true or false, got {getattr(trace, key)!r}")
    if trace.aa * trace.secondary > MAX_SAMPLES:
        raise r.error(
            "secondary", f"aa x secondary must be <= {MAX_SAMPLES} samples a pixel, got {trace.aa * trace.secondary}"
        )
    d = MarchSettings()
    march = MarchSettings(
        t_start_m=r.number("ss_start", d.t_start_m, positive=True),
        growth=r.number("ss_growth", d.growth, positive=True),
        steps=r.number("ss_steps", d.steps, integer=True, minimum=1, maximum=MAX_MARCH_STEPS),
        thickness_m=r.number("ss_thickness", d.thickness_m, positive=True),
    )
    if march.growth <= 1:
        raise r.error("ss_growth", f"must be > 1, got {march.growth}")
    mode = r.table.get("real_geometry", GeometrySettings.mode)
    if mode not in REAL_GEOMETRY_MODES:
        raise r.error("real_geometry", f"expected one of {list(REAL_GEOMETRY_MODES)}, got {mode!r}")
    planes = r.table.get("extend_planes", GeometrySettings.extend_planes)
    if not isinstance(planes, bool):
        raise r.error("extend_planes", f"expected true or false, got {planes!r}")
    geometry = GeometrySettings(mode=mode, extend_planes=planes)
    cull = r.table.get("cull", CullSettings.enabled)
    if not isinstance(cull, bool):
        raise r.error("cull", f"expected true or false, got {cull!r}")
    cull_settings = CullSettings(
        enabled=cull, tolerance=r.number("cull_tolerance", CullSettings.tolerance, positive=True)
    )
    return Scene(capture, environment, objects, trace, march, path, sequence, geometry, cull_settings)
