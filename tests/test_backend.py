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
