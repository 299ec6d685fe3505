"""Choice of the Dr.Jit / Mitsuba backend.

Dr.Jit's LLVM backend loads libLLVM at run time. LLVM 15 aborts the process inside
kernels that use ``fminimum`` ("Cannot select: fminimum"), and older releases lack
features Dr.Jit needs, so we point ``DRJIT_LIBLLVM_PATH`` at the newest libLLVM >= 16
before drjit is imported anywhere. This module must therefore be imported before
``drjit`` / ``mitsuba``; ``mixray/__init__.py`` does so first.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
import re
from dataclasses import dataclass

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

# On an x86 CPU with AVX2 but without AVX-512 LLVM scalarises every masked gather unless the
# target says gathers are fast (Skylake and later do; AMD Zen and older Intel do not): the
# march's texel reads then cost a branch and a load per lane (docs/method/kernels.md).
_FAST_GATHER = "+fast-gather"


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
    if device == "cpu":
        tune_llvm_target()
    return variant


@dataclass(frozen=True)
class LLVMTarget:
    """What Dr.Jit's LLVM backend compiles kernels for: the CPU name, LLVM's feature string
    and the lanes per vector."""

    cpu: str
    features: str
    vector_width: int

    def has(self, feature: str) -> bool:
        """Whether ``features`` holds ``feature`` ("+avx2", "-avx512f", ...) as one entry."""
        return feature in self.features.split(",")


@functools.lru_cache(maxsize=1)
def _drjit_core():
    """drjit-core's library, for its LLVM target functions (C++ symbols that Dr.Jit's
    Python module does not wrap); None where it or they cannot be found."""
    import drjit as dr

    try:
        lib = ctypes.CDLL(os.path.join(dr.__path__[0], "libdrjit-core.so"))
        getters = lib._Z19jit_llvm_target_cpuv, lib._Z24jit_llvm_target_featuresv, lib._Z21jit_llvm_vector_widthv
        setter = lib._Z19jit_llvm_set_targetPKcS0_j
    except (OSError, AttributeError):
        return None
    for getter, restype in zip(getters, (ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32)):
        getter.restype, getter.argtypes = restype, []
    setter.restype, setter.argtypes = None, [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    return lib


def llvm_target() -> LLVMTarget | None:
    """The LLVM backend's current target, or None where drjit-core does not say."""
    lib = _drjit_core()
    cpu = lib._Z19jit_llvm_target_cpuv() if lib is not None else None
    if not cpu:
        return None
    return LLVMTarget(cpu.decode(), lib._Z24jit_llvm_target_featuresv().decode(), int(lib._Z21jit_llvm_vector_widthv()))


def tune_llvm_target() -> LLVMTarget | None:
    """Where LLVM would scalarise gathers (x86 with AVX2, without AVX-512 and without
    ``+fast-gather``), let it emit the hardware's; ``MIXRAY_LLVM_TARGET=default`` keeps
    Dr.Jit's target. Returns the target kernels compile for from now on (None where
    drjit-core does not say)."""
    choice = os.environ.get("MIXRAY_LLVM_TARGET", "auto")
    if choice not in ("auto", "default"):
        raise BackendError(f"MIXRAY_LLVM_TARGET={choice!r}: expected 'auto' or 'default'")
    target = llvm_target()
    if target is None or choice == "default":
        return target
    if not target.has("+avx2") or target.has("+avx512f") or target.has(_FAST_GATHER):
        return target
    return set_llvm_target(LLVMTarget(target.cpu, f"{target.features},{_FAST_GATHER}", target.vector_width))


def set_llvm_target(target: LLVMTarget) -> LLVMTarget | None:
    """Compile the kernels not compiled yet for ``target`` (Dr.Jit keys its kernel cache
    on the target too); returns the backend's target after it. The vector width must stay:
    Mitsuba picks its ray-tracing entry points for the width its variant started with, and
    kernels of another width miss every virtual object."""
    lib, current = _drjit_core(), llvm_target()
    if lib is None or current is None:
        return current
    if target.vector_width != current.vector_width:
        raise ValueError(
            f"vector width {target.vector_width} != {current.vector_width}: Mitsuba's ray tracing needs the latter"
        )
    lib._Z19jit_llvm_set_targetPKcS0_j(target.cpu.encode(), target.features.encode(), target.vector_width)
    return llvm_target()


def ensure_variant() -> str:
    """Select the CPU variant unless a variant is already active."""
    import mitsuba as mi

    return mi.variant() or use("cpu")
