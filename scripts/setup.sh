#!/usr/bin/env bash
# Idempotent set-up on a fresh Debian/Ubuntu machine: libLLVM >= 16 for Dr.Jit's CPU
# backend (Debian: libllvm19; LLVM 15 aborts with "Cannot select: fminimum") and
# libusb-1.0 (Open3D will not import without it), then a virtual environment with mixray
# and its dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

have_llvm() {
  for f in /usr/lib/*-linux-gnu/libLLVM*.so* /usr/lib/llvm-*/lib/libLLVM*.so* /usr/lib64/libLLVM*.so*; do
    [ -e "$f" ] || continue
    v=$(basename "$f" | sed -nE 's/^libLLVM[-.]?(so\.)?([0-9]+).*/\2/p')
    [ -n "$v" ] && [ "$v" -ge 16 ] && return 0
  done
  return 1
}

have_libusb() { ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so"; }

# mixray view's browser test drives Debian's Chromium (Playwright cannot download its own here).
have_chromium() { command -v chromium >/dev/null 2>&1; }

# Debian packages: libLLVM >= 16 for Dr.Jit, libusb-1.0 for importing Open3D, Chromium for the viewer's browser test.
missing=()
have_llvm || missing+=(libllvm19)
have_libusb || missing+=(libusb-1.0-0)
have_chromium || missing+=(chromium)
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}" >&2
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
stamp="$VENV/.mixray-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -e ".[test,compare]"
  touch "$stamp"
fi
