#!/usr/bin/env bash
# The main job of the README: set up .venv if needed, then build the demo scene
# headless with bpy, render the animation into out/frames/*.png + out/demo.gif and
# save out/demo.blend. Extra arguments go to scripts/demo.py (--help lists them).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
exec "$ROOT/.venv/bin/python" "$ROOT/scripts/demo.py" "$@"
