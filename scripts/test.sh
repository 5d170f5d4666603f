#!/usr/bin/env bash
# The test command of the README: set up .venv if needed, run the whole suite.
# Extra arguments go to pytest (e.g. ./scripts/test.sh -q tests/test_docs.py).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
rc=0
"$ROOT/.venv/bin/python" -m pytest "$@" || rc=$?
if [ "$rc" -eq 5 ]; then
  echo "test.sh: pytest collected no tests: that is a failure" >&2
fi
exit "$rc"
