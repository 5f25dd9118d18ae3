#!/usr/bin/env bash
# Creates ./.venv and installs the project with its dev tools. Safe to run again: it only
# installs what is missing. Honours PYTHON (default python3.11, then python3).
#
# torch: on a machine without an NVIDIA GPU a CPU build is installed first (torch==$MAPLE_TORCH_CPU,
# default 2.13.0, from the pip index/find-links configured on this machine, or from
# $TORCH_INDEX_URL when set, e.g. https://download.pytorch.org/whl/cpu). With a GPU, the
# project's open range (torch>=2.2) lets pip keep or choose a CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-}
if [ -z "$PY" ]; then
  if command -v python3.11 >/dev/null 2>&1; then PY=python3.11; else PY=python3; fi
fi
VENV=${MAPLE_VENV:-.venv}
if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV with $($PY --version)"
  "$PY" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip --quiet --disable-pip-version-check)
# pip on these machines warns about configured local index folders it does not need: hide that.
pip_install() {
  "${PIP[@]}" install "$@" 2>&1 | { grep -v "^WARNING: Location 'file:" || true; }
}

if ! "$VENV/bin/python" -c "import torch" >/dev/null 2>&1; then
  if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
    echo "[setup] NVIDIA GPU found: torch comes from the project's requirements (CUDA build)"
  else
    ver=${MAPLE_TORCH_CPU:-2.13.0}
    echo "[setup] no GPU: installing the CPU build torch==$ver"
    if [ -n "${TORCH_INDEX_URL:-}" ]; then
      pip_install "torch==$ver" --index-url "$TORCH_INDEX_URL"
    else
      pip_install "torch==$ver"
    fi
  fi
fi

stamp="$VENV/.maple-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[setup] installing maple-workbench (editable) with dev extras"
  pip_install -e ".[dev]"
  touch "$stamp"
fi
