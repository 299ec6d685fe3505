"""libLLVM discovery: never LLVM <= 15 (it aborts with 'Cannot select: fminimum')."""

from __future__ import annotations

import pytest

from mixray import backend


def fake_libs(tmp_path, monkeypatch, names):
    for n in names:
        (tmp_path / n).write_bytes(b"")
    monkeypatch.setattr(backend, "_SEARCH_GLOBS", (str(tmp_path / "libLLVM*.so*"),))


def test_newest_suitable_libllvm_is_chosen(tmp_path, monkeypatch):
    """Among 14, 15, 17 and 19 on the search path, 19 (the newest, and >= 16) is chosen."""
    fake_libs(tmp_path, monkeypatch, ["libLLVM-14.so.1", "libLLVM-15.so", "libLLVM-17.so.1", "libLLVM.so.19.1"])
    assert backend.find_libllvm().endswith("libLLVM.so.19.1")


def test_llvm15_is_never_picked(tmp_path, monkeypatch):
    """With only LLVM 14 and 15 found, none is picked; one forced by DRJIT_LIBLLVM_PATH is
    refused with an error that names the package to install."""
    fake_libs(tmp_path, monkeypatch, ["libLLVM-15.so", "libLLVM-15.so.1", "libLLVM-14.so"])
    assert backend.find_libllvm() is None
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "libLLVM-15.so"))
    with pytest.raises(backend.BackendError, match="libllvm19"):
        backend.configure_llvm()


def test_version_parsing():
    """The major version from both naming schemes (libLLVM-N.so and libLLVM.so.N.M.K)."""
    assert backend._llvm_major("/usr/lib/libLLVM-19.so") == 19
    assert backend._llvm_major("/usr/lib/libLLVM.so.16.0.6") == 16
    assert backend._llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15


def test_cuda_without_gpu_fails_clearly():
    """Asking for CUDA on a machine without a GPU raises BackendError naming cuda (and the
    CPU backend is usable again afterwards)."""
    import mitsuba as mi

    if "cuda_ad_rgb" in mi.variants():
        try:
            import drjit as dr

            has_gpu = dr.has_backend(dr.JitBackend.CUDA)
        except Exception:
            has_gpu = False
        if has_gpu:
            pytest.skip("a CUDA device is present")
    with pytest.raises(backend.BackendError, match="cuda"):
        backend.use("cuda")
    backend.use("cpu")


def _own_llvm_target() -> backend.LLVMTarget | None:
    """Dr.Jit's own target on this machine, read in a child that keeps it."""
    import json
    import os
    import subprocess
    import sys

    code = (
        "import json, dataclasses, mixray.backend as b; b.use('cpu'); t = b.llvm_target(); "
        "print(json.dumps(dataclasses.asdict(t) if t else None))"
    )
    env = dict(os.environ, MIXRAY_LLVM_TARGET="default")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    fields = json.loads(out.stdout.strip().splitlines()[-1])
    return backend.LLVMTarget(**fields) if fields else None


def test_fast_gathers_are_asked_for_only_where_llvm_would_scalarise_them():
    """The target kernels compile for in this process is Dr.Jit's own (read in a child with
    MIXRAY_LLVM_TARGET=default) with the rule applied: on x86 with AVX2, without AVX-512
    and without +fast-gather, +fast-gather is added once; the CPU and the vector width never
    change; elsewhere, or with the variable set to default here too, nothing changes."""
    import os

    backend.use("cpu")
    own, now = _own_llvm_target(), backend.llvm_target()
    if own is None:
        pytest.skip("drjit-core does not report its LLVM target here")
    assert (now.cpu, now.vector_width) == (own.cpu, own.vector_width)
    features = own.features.split(",")
    scalarised = "+avx2" in features and "+avx512f" not in features and "+fast-gather" not in features
    if scalarised and os.environ.get("MIXRAY_LLVM_TARGET", "auto") != "default":
        assert now.features == own.features + ",+fast-gather"
    else:
        assert now == own


def test_the_vector_width_cannot_change_under_mitsuba():
    """Kernels of another width than the variant started with miss every virtual object
    (Mitsuba chose its ray-tracing entry points for that width), so it is refused."""
    from dataclasses import replace

    backend.use("cpu")
    now = backend.llvm_target()
    if now is None:
        pytest.skip("drjit-core does not report its LLVM target here")
    with pytest.raises(ValueError, match="vector width"):
        backend.set_llvm_target(replace(now, vector_width=2 * now.vector_width))
    assert backend.llvm_target() == now


def test_kernels_agree_across_llvm_targets():
    """A gather-and-arithmetic kernel gives bit-identical values compiled for Dr.Jit's own
    target and for the tuned one (integer gathers, and float operations that round alike
    at any vector width), so the target changes speed, not answers."""
    import drjit as dr
    import mitsuba as mi

    backend.use("cpu")
    tuned = backend.llvm_target()
    own = _own_llvm_target()
    if own is None or own == tuned:
        pytest.skip("one LLVM target only on this machine")

    def kernel():
        table = dr.arange(mi.Float, 1000) * 0.37 + 1.0
        index = mi.UInt32((dr.arange(mi.UInt32, 4099) * 2654435761) % 1000)
        x = dr.gather(mi.Float, table, index, index % 7 != 0)
        y = dr.sqrt(x) * 3.0 - dr.rcp(x + 1.0)
        dr.eval(y)
        return y.numpy()

    try:
        backend.set_llvm_target(own)
        a = kernel()
        backend.set_llvm_target(tuned)
        b = kernel()
    finally:
        backend.set_llvm_target(tuned)
    assert (a == b).all()


def test_a_bad_llvm_target_choice_is_named(monkeypatch):
    """MIXRAY_LLVM_TARGET takes 'auto' or 'default'; anything else stops with the variable named."""
    monkeypatch.setenv("MIXRAY_LLVM_TARGET", "fast")
    with pytest.raises(backend.BackendError, match="MIXRAY_LLVM_TARGET"):
        backend.tune_llvm_target()
