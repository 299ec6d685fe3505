"""Atomic outputs: files appear whole under their names or not at all."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager

_UMASK = os.umask(0o022)  # read once, at import (single-threaded): os.umask can only be read by setting it
os.umask(_UMASK)


@contextmanager
def atomic_outputs(out_dir: str):
    """Yield a staging folder inside ``out_dir``; on success its files move into ``out_dir``
    in name order, on failure they are discarded."""
    os.makedirs(out_dir, exist_ok=True)
    stage = tempfile.mkdtemp(prefix=".mixray-", dir=out_dir)
    try:
        yield stage
        for name in sorted(os.listdir(stage)):
            os.replace(os.path.join(stage, name), os.path.join(out_dir, name))
    finally:
        shutil.rmtree(stage, ignore_errors=True)


@contextmanager
def atomic_file(path: str):
    """Yield a temporary path beside ``path`` (same extension, for writers that choose the
    format by it), renamed onto ``path`` when the block succeeds."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=os.path.splitext(path)[1], dir=folder)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes it private; an output gets the modes open() would give
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path: str, data: dict) -> None:
    """``data`` as indented JSON (NumPy scalars as floats), atomically."""
    with atomic_file(str(path)) as tmp, open(tmp, "w") as fh:
        json.dump(data, fh, indent=2, default=float)


def write_text(path: str, text: str) -> None:
    with atomic_file(str(path)) as tmp, open(tmp, "w") as fh:
        fh.write(text)
