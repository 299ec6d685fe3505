"""The fuzz suite's pass criterion and its case folders."""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings

from mixray.errors import InputError

from .conftest import OUTCOMES


def assert_named(exc: InputError, needs_field: bool = True) -> None:
    """An InputError's message is one line naming the file (and the field or offset)."""
    text = str(exc)
    assert "\n" not in text and "\r" not in text, f"message spans lines: {text!r}"
    shown = (exc.file or "").replace("\r", "\\r").replace("\n", "\\n")  # as InputError writes it
    assert exc.file and text.startswith(shown), f"message names no file: {text!r}"
    if needs_field:
        assert exc.field, f"message names no field: {text!r}"


def check_case(prop: str, load, needs_field: bool = True):
    """Run one case: it loads (returns the result), or raises an InputError that
    ``assert_named`` accepts; anything else fails the case."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = load()
    except InputError as exc:
        assert_named(exc, needs_field)
        OUTCOMES[(prop, "InputError" if exc.field else "InputError, file only")] += 1
        return None
    except BaseException:
        OUTCOMES[(prop, "other")] += 1
        raise
    OUTCOMES[(prop, "loaded")] += 1
    return result


class CaseFolder:
    """A folder emptied before each case (hypothesis cases cannot use pytest's tmp_path)."""

    def __init__(self, parent: str):
        self.path = tempfile.mkdtemp(dir=parent)

    def fresh(self, files: dict[str, bytes]) -> str:
        shutil.rmtree(self.path)
        os.makedirs(self.path)
        for name, data in files.items():
            p = os.path.join(self.path, name)
            os.makedirs(os.path.dirname(p), exist_ok=True)
            with open(p, "wb") as fh:
                fh.write(data)
        return self.path
