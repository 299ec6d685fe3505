#!/usr/bin/env bash
# Idempotent set-up on a fresh Debian/Ubuntu machine: libLLVM >= 16 for Dr.Jit's CPU
# backend (Debian: libllvm19; LLVM 15 aborts with "Cannot select: fminimum"), then a
# virtual environment with mixray and its dependencies.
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

if ! have_llvm; then
  echo "setup: no libLLVM >= 16 found; installing Debian's libllvm19" >&2
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19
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
