#!/usr/bin/env bash
# Create .venv (Python 3.11 + bpy 5.0.1 + numpy<2 + scikit-image + test tools)
# if it is absent or incomplete. Idempotent; run by test.sh, demo.sh and .ci/run.
# Everything lands inside the clone's .venv; set PYTHON to pick an interpreter.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
REQS="$ROOT/scripts/requirements-dev.txt"
CHECK="import bpy, numpy, numba, skimage.measure, PIL, imageio, pytest, pxr, distributed, hypothesis; assert numpy.__version__ < '2'"

if [ -x "$VENV/bin/python" ] && "$VENV/bin/python" -c "$CHECK" >/dev/null 2>&1 \
   && [ -x "$VENV/bin/ruff" ]; then
  exit 0
fi

find_python() {
  local cand
  for cand in "${PYTHON:-}" python3.11 python3 python; do
    [ -n "$cand" ] || continue
    command -v "$cand" >/dev/null 2>&1 || continue
    if "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      echo "$cand"
      return 0
    fi
  done
  return 1
}

if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
  if ! PY311="$(find_python)"; then
    echo "bootstrap: Python 3.11 is required (bpy 5.0.1 is built for it)." >&2
    echo "bootstrap: install it (e.g. 'apt install python3.11 python3.11-venv' or pyenv)," >&2
    echo "bootstrap: or point PYTHON at a 3.11 interpreter." >&2
    exit 1
  fi
  echo "bootstrap: creating $VENV with $PY311" >&2
  rm -rf "$VENV"
  "$PY311" -m venv "$VENV"
fi
echo "bootstrap: installing $REQS into $VENV (first run downloads bpy, ~400 MB)" >&2
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -r "$REQS"
if ! "$VENV/bin/python" -c "$CHECK"; then
  echo "bootstrap: $VENV is still incomplete after pip install; see the errors above" >&2
  exit 1
fi
echo "bootstrap: ready ($("$VENV/bin/python" -c 'import bpy; print("Blender", bpy.app.version_string)'))" >&2
