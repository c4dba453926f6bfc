#!/usr/bin/env bash
# The main job on a fresh machine: set up .venv (reused when complete), then run the demo on the
# bundled generated sparring session. Extra arguments pass through (e.g. --quick).
set -euo pipefail
cd "$(dirname "$0")/.."
tools/venv.sh
exec .venv/bin/python -m swordblock_addon demo --out "${SWORDBLOCK_DEMO_OUT:-out/demo}" "$@"
