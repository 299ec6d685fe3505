"""An on-disk cache of set-up that depends only on the environment map (its spectrum, glossy
maps): a function's result keyed by a hash of its arguments and of the source file that
computes it, so a code change never serves a stale value.

The folder is ``$MIXRAY_CACHE`` (``off`` disables the cache), else
``$XDG_CACHE_HOME/mixray``, else ``~/.cache/mixray``. Entries are pickles written
atomically; an unreadable entry is recomputed.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np


def cache_dir() -> Path | None:
    """The cache folder, or None when ``MIXRAY_CACHE=off``."""
    value = os.environ.get("MIXRAY_CACHE")
    if value is not None:
        return None if value.lower() in ("", "off", "0", "false") else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mixray"


def _digest(h, value) -> None:
    """Feed an argument into the hash: arrays by dtype, shape and bytes; objects with a
    ``cache_key`` by it; the rest by repr."""
    if isinstance(value, np.ndarray):
        h.update(f"{value.dtype}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif hasattr(value, "cache_key"):
        _digest(h, value.cache_key())
    elif isinstance(value, (tuple, list)):
        for v in value:
            _digest(h, v)
    else:
        h.update(repr(value).encode())


def disk_cached(fn):
    """Cache ``fn``'s results on disk, keyed by its arguments and its module's source."""
    source = inspect.getsourcefile(fn)
    code = hashlib.sha256(Path(source).read_bytes()).hexdigest() if source else ""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        folder = cache_dir()
        if folder is None:
            return fn(*args, **kwargs)
        h = hashlib.sha256(f"{fn.__module__}.{fn.__qualname__}{code}".encode())
        _digest(h, args)
        _digest(h, sorted(kwargs.items()))
        path = folder / f"{fn.__name__}-{h.hexdigest()[:32]}.pkl"
        try:
            with open(path, "rb") as fh:
                return pickle.load(fh)
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError):
            pass
        result = fn(*args, **kwargs)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, staging = tempfile.mkstemp(dir=folder, suffix=".tmp")
        except OSError:
            return result  # a read-only disk only costs the recomputation
        try:
            with os.fdopen(fd, "wb") as fh:
                pickle.dump(result, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(staging, path)
        except OSError:
            os.unlink(staging)  # a full disk: no partial entry is left
        return result

    return wrapper
