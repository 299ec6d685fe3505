"""The scene file behind a session: the objects, environment and exposure as the TOML gives
them, checked with the scene files' own validation, and written back with the keys the file
was loaded with (tomlkit keeps its comments and layout).

Object tables hold TOML values (``mesh`` as written, relative to the scene's folder, or an
absolute path for an uploaded mesh); parsing a table gives exactly the object that loading
the saved file gives, so a saved scene renders as the session did.
"""

from __future__ import annotations

import copy
import math
import os
import shutil
import tomllib
from dataclasses import dataclass, field

import numpy as np
import tomlkit

from ..errors import InputError
from ..io.atomic import write_text
from ..io.scene_file import parse_material, parse_object
from ..render.environment import euler_xyz_matrix, up_yaw_matrix
from ..render.virtual import MESH_FORMATS, Placement, VirtualObject


@dataclass
class ObjectEntry:
    """One object of the session: its TOML table (plain values), the index of the table in
    the loaded file it came from (None: added in the session) and, for an uploaded mesh, the
    file's name to give it beside a saved scene."""

    table: dict
    origin: int | None = None
    upload_name: str | None = None
    edited: set = field(default_factory=set)  # keys changed in the session


def _vector(body: dict, key: str, where: str) -> tuple:
    v = body[key]
    if not isinstance(v, list) or len(v) != 3 or not all(_is_number(x) for x in v):
        raise InputError(where, key, f"expected a list of 3 finite numbers, got {v!r}")
    return tuple(float(x) for x in v)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def placement_fields(body: dict, where: str) -> dict:
    """The ``translate`` / ``rotate`` (lists of 3) and ``scale`` (a positive number or 3) of a request, checked."""
    out = {}
    for key in ("translate", "rotate"):
        if key in body:
            out[key] = list(_vector(body, key, where))
    if "scale" in body:
        s = body["scale"]
        if isinstance(s, list):
            s = list(_vector(body, "scale", where))
            if min(s) <= 0:
                raise InputError(where, "scale", f"must be positive, got {s}")
        elif not _is_number(s) or s <= 0:
            raise InputError(where, "scale", f"expected a positive number or a list of 3, got {s!r}")
        out["scale"] = s if isinstance(s, list) else float(s)
    return out


def table_placement(table: dict) -> Placement:
    """The Placement a scene file's object table means."""
    scale = table.get("scale", 1.0)
    return Placement(
        tuple(float(x) for x in table.get("translate", (0.0, 0.0, 0.0))),
        tuple(float(x) for x in table.get("rotate", (0.0, 0.0, 0.0))),
        tuple(float(x) for x in scale) if isinstance(scale, list) else float(scale),
    )


class SceneDocument:
    """The editable part of a loaded scene file: object tables, environment orientation and
    exposure, with the loaded text kept for saving."""

    def __init__(self, path: str):
        self.path = os.path.abspath(path)
        self.base = os.path.dirname(self.path)
        with open(self.path, encoding="utf-8") as fh:
            self.text = fh.read()
        doc = tomllib.loads(self.text)
        self.objects = [ObjectEntry(copy.deepcopy(t), k) for k, t in enumerate(doc.get("object", []))]
        env = doc["envmap"]
        self.env_keys = "up" if "up" in env else "rotation"
        self.rotation = [float(x) for x in env.get("rotation", (0.0, 0.0, 0.0))]
        self.up = [float(x) for x in env["up"]] if "up" in env else None
        self.yaw = float(env.get("yaw", 0.0))
        self.env_edited = False
        self.capture_table = "sequence" if "sequence" in doc else "capture"

    def env_matrix(self) -> np.ndarray:
        """The environment's env-to-world rotation (3 x 3) as the saved keys give it."""
        if self.env_keys == "up":
            return up_yaw_matrix(self.up, self.yaw)
        return euler_xyz_matrix(self.rotation)

    def set_environment(self, body: dict) -> None:
        """``rotation`` (XYZ Euler degrees, scenes oriented by ``rotation``) or ``yaw``
        (degrees, scenes oriented by ``up``), checked."""
        where = "PATCH /api/environment"
        if "rotation" in body:
            if self.env_keys == "up":
                raise InputError(where, "rotation", "this scene orients its map by 'up' and 'yaw': send 'yaw'")
            self.rotation = list(_vector(body, "rotation", where))
            self.env_edited = True
        if "yaw" in body:
            if self.env_keys != "up":
                raise InputError(where, "yaw", "this scene orients its map by 'rotation': send 'rotation'")
            if not _is_number(body["yaw"]):
                raise InputError(where, "yaw", f"expected a finite number, got {body['yaw']!r}")
            self.yaw = float(body["yaw"])
            self.env_edited = True

    def material_table(self, body, where: str) -> dict:
        """A ``material`` request checked as the scene file's [object.material] is."""
        if not isinstance(body, dict):
            raise InputError(where, "material", "expected an object")
        table = copy.deepcopy(body)
        parse_material(table, where, "material", self.base)
        return table

    def parse_table(self, table: dict, index: int) -> VirtualObject:
        """The object of an [[object]] table at position ``index``, as loading a saved scene
        builds it (Mitsuba shapes loaded: call on the render thread)."""
        return parse_object(table, self.path, index, self.base)

    def resolve_mesh(self, mesh: str, uploads: str) -> tuple[str, str | None]:
        """(path for the table, upload name) of a requested mesh: a file under the scene's folder
        (relative path, no way out of it) or ``upload/NAME`` from this session's uploads."""
        where = "POST /api/objects"
        if not isinstance(mesh, str) or not mesh:
            raise InputError(where, "mesh", f"expected a file name, got {mesh!r}")
        if mesh.startswith("upload/"):
            name = mesh.removeprefix("upload/")
            path = os.path.join(uploads, name)
            if os.path.basename(name) != name or not os.path.isfile(path):
                raise InputError(where, "mesh", f"no uploaded mesh named {name!r}")
            return path, name
        full = os.path.realpath(os.path.join(self.base, mesh))
        if os.path.isabs(mesh) or os.path.commonpath([full, os.path.realpath(self.base)]) != os.path.realpath(
            self.base
        ):
            raise InputError(where, "mesh", "give a path relative to the scene's folder, inside it")
        if os.path.splitext(mesh)[1].lower() not in MESH_FORMATS:
            raise InputError(where, "mesh", f"unsupported mesh format: use one of {list(MESH_FORMATS)}")
        return mesh, None

    def save(self, target: str, exposure: float) -> str:
        """Write the scene as it is now to ``target`` (a path in the scene's folder): the
        loaded file's text with its object tables, environment orientation and exposure
        (``exposure``, the number in use) replaced; uploaded meshes are copied beside it."""
        doc = tomlkit.parse(self.text)
        doc[self.capture_table]["exposure"] = float(exposure)
        if self.env_edited:
            if self.env_keys == "up":
                doc["envmap"]["yaw"] = self.yaw
            else:
                doc["envmap"]["rotation"] = self.rotation
        originals = doc.get("object")
        tables = tomlkit.aot()
        for entry in self.objects:
            tables.append(self._saved_table(entry, originals, os.path.dirname(target)))
        if originals is not None or self.objects:
            doc["object"] = tables
        write_text(target, tomlkit.dumps(doc))
        return target

    def _saved_table(self, entry: ObjectEntry, originals, folder: str):
        values = dict(entry.table)
        if entry.upload_name is not None:
            name = free_name(folder, entry.upload_name)
            shutil.copyfile(entry.table["mesh"], os.path.join(folder, name))
            values["mesh"] = name
        if entry.origin is None:
            return tomlkit.item(values)
        table = originals[entry.origin]
        for key in entry.edited:
            if key == "material":
                table["material"] = tomlkit.item(values["material"])
            else:
                table[key] = values[key]
        return table


def free_name(folder: str, name: str) -> str:
    """``name``, or ``stem-N.ext`` for the first N that names no file in ``folder``."""
    stem, ext = os.path.splitext(name)
    candidate, n = name, 1
    while os.path.exists(os.path.join(folder, candidate)):
        n += 1
        candidate = f"{stem}-{n}{ext}"
    return candidate


def default_save_name(scene_path: str) -> str:
    """The first ``<stem>.edited[-N].toml`` beside the scene that does not exist yet."""
    stem = os.path.splitext(os.path.basename(scene_path))[0]
    return free_name(os.path.dirname(os.path.abspath(scene_path)), f"{stem}.edited.toml")
