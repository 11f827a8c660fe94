#!/usr/bin/env bash
# The README's first command: install what is missing, then simulate the demo dive and process it end to end.
# Usage: bash scripts/demo.sh [DIR] [seafloor demo options]   (default DIR: ./seafloor-demo)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/bootstrap.sh
exec .venv/bin/seafloor demo "$@"
