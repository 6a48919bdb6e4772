#!/usr/bin/env bash
# LeRobot >= 0.6 (depth features) in its own environment, for the optional depth checks of
# tests/lerobot_depth.rs (`make lerobot06-venv`; `make test` uses it when it exists) and to rebuild
# the fixtures tests/fixtures/lerobot06/ (tests/python/make_lerobot_depth_dataset.py).
#
# The package registry's newest lerobot is 0.4.4 (no depth), so 0.6.2 is installed from its source:
#   LEROBOT_SRC   a lerobot source tree or archive (default: the git commit below, needs github.com)
#   LEROBOT06_VENV  where (default ~/.cache/ropa/venv-lerobot06)
# Its dependencies (torch 2.10.0, PyAV, datasets, ...) come from the registry. It needs Python >= 3.12
# (PYTHON312, default: the first python3.12 on PATH or under ~/.pyenv).
set -euo pipefail
COMMIT=7427f31801f944f5ec9ce53cda02862ce7d1638b   # lerobot 0.6.2
SRC="${LEROBOT_SRC:-git+https://github.com/huggingface/lerobot@$COMMIT}"
VENV="${LEROBOT06_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/ropa/venv-lerobot06}"
# a candidate counts only if it runs (a pyenv shim for a version not selected does not)
PY="${PYTHON312:-}"
if [ -z "$PY" ]; then
  for c in python3.13 python3.12 "$HOME"/.pyenv/versions/3.1[23]*/bin/python3; do
    if "$c" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then PY="$c"; break; fi
  done
fi
if [ -z "$PY" ]; then
  echo "error: lerobot 0.6 needs Python >= 3.12: set PYTHON312=/path/to/python3.12" >&2
  exit 1
fi
export OMP_NUM_THREADS=2 MKL_NUM_THREADS=2
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet "torch==2.10.0" "torchvision==0.25.0" "torchcodec==0.10.0"
"$VENV/bin/python" -m pip install --quiet "lerobot[dataset] @ $SRC" 2>/dev/null \
  || "$VENV/bin/python" -m pip install --quiet "$SRC[dataset]"
"$VENV/bin/python" -c "import lerobot, importlib.metadata as m; print('lerobot', m.version('lerobot'), 'in $VENV')"
