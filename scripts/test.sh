#!/usr/bin/env bash
# The README's second command (and CI's): install what is missing, then run the test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -m slow` for the slow checks.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/bootstrap.sh
if [ $# -eq 0 ]; then set -- -m "not slow"; fi
exec .venv/bin/python -m pytest "$@"
