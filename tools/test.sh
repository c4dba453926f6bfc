#!/usr/bin/env bash
# Set up the pinned environment (tools/venv.sh) and run the tests: tools/test.sh [pytest args].
set -euo pipefail
cd "$(dirname "$0")/.."
tools/venv.sh
exec .venv/bin/python -m pytest -q "$@"
