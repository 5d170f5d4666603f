#!/usr/bin/env bash
# Create .venv (Python 3.11 + bpy 5.0.1 + numpy<2 + scikit-image + test tools)
# if it is absent. Idempotent; sourced by test.sh and demo.sh.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY311="$(command -v python3.11 || true)"
if [ -z "$PY311" ]; then
  echo "bootstrap: Python 3.11 is required (bpy 5.0.1 is built for it)" >&2
  exit 1
fi
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import bpy, skimage, pytest" 2>/dev/null; then
  echo "bootstrap: creating $VENV (first run downloads bpy, ~800 MB installed)" >&2
  "$PY311" -m venv "$VENV"
  "$VENV/bin/pip" install -q --disable-pip-version-check -r "$ROOT/scripts/requirements-dev.txt"
fi
