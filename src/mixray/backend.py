"""Choice of the Dr.Jit / Mitsuba backend.

Dr.Jit's LLVM backend loads libLLVM at run time. LLVM 15 aborts the process inside
kernels that use ``fminimum`` ("Cannot select: fminimum"), and older releases lack
features Dr.Jit needs, so we point ``DRJIT_LIBLLVM_PATH`` at the newest libLLVM >= 16
before drjit is imported anywhere. This module must therefore be imported before
``drjit`` / ``mitsuba``; ``mixray/__init__.py`` does so first.
"""

from __future__ import annotations

import glob
import os
import re

MIN_LLVM_MAJOR = 16

_SEARCH_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)

VARIANTS = {"cpu": "llvm_ad_rgb", "cuda": "cuda_ad_rgb"}


class BackendError(RuntimeError):
    """No usable compute backend (libLLVM missing, no CUDA device...)."""


def _llvm_major(path: str) -> int | None:
    """Major version of a libLLVM file from its name (libLLVM-19.so, libLLVM.so.19.1)."""
    name = os.path.basename(path)
    m = re.match(r"libLLVM[-.]?(?:so\.)?(\d+)", name) or re.search(r"\.so\.(\d+)", name)
    return int(m.group(1)) if m else None


def find_libllvm(min_major: int = MIN_LLVM_MAJOR) -> str | None:
    """Path of the newest libLLVM with major version >= ``min_major``, or None."""
    found: dict[int, str] = {}
    for pattern in _SEARCH_GLOBS:
        for path in sorted(glob.glob(pattern)):
            major = _llvm_major(path)
            if major is None or major < min_major or not os.path.isfile(path):
                continue
            found.setdefault(major, path)
    return found[max(found)] if found else None


def configure_llvm() -> str:
    """Set DRJIT_LIBLLVM_PATH to a suitable libLLVM (>= 16) and return it.

    A user-provided DRJIT_LIBLLVM_PATH is kept if its version is acceptable.
    """
    current = os.environ.get("DRJIT_LIBLLVM_PATH")
    if current and os.path.isfile(current):
        major = _llvm_major(current)
        if major is not None and major >= MIN_LLVM_MAJOR:
            return current
    path = find_libllvm()
    if path is None:
        raise BackendError(
            "mixray needs libLLVM >= 16 for Dr.Jit's CPU backend and found none "
            "(LLVM 15 and older crash with 'Cannot select: fminimum'). Install it, e.g. "
            "`apt-get install libllvm19` on Debian/Ubuntu, or set DRJIT_LIBLLVM_PATH "
            "to a libLLVM.so of version 16 or newer."
        )
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


def use(device: str = "cpu") -> str:
    """Select the Mitsuba variant for ``device`` ('cpu' or 'cuda') and return its name."""
    if device not in VARIANTS:
        raise BackendError(f"unknown device {device!r}: choose one of {sorted(VARIANTS)}")
    import mitsuba as mi

    variant = VARIANTS[device]
    if mi.variant() == variant:
        return variant
    try:
        mi.set_variant(variant)
    except Exception as exc:  # Mitsuba raises ImportError/RuntimeError without a GPU
        if device == "cuda":
            raise BackendError(
                f"--device cuda needs an NVIDIA GPU with a working CUDA driver and OptiX; "
                f"Mitsuba could not start variant {variant}: {exc}"
            ) from exc
        raise BackendError(f"Mitsuba could not start variant {variant}: {exc}") from exc
    return variant


def ensure_variant() -> str:
    """Select the CPU variant unless a variant is already active."""
    import mitsuba as mi

    return mi.variant() or use("cpu")
