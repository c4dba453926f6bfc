#!/usr/bin/env bash
# Set up the pinned environments (tools/venv.sh), run the linter (ruff, ruff.toml), then the
# tests on bpy 5.0.1 (.venv) and on bpy 4.5.x, Blender 4.5 LTS (.venv-4.5):
# tools/test.sh [pytest args]. Fails if the linter or either run fails, with its exit code
# (a failing run's before 5, pytest's "collected no tests").
set -euo pipefail
cd "$(dirname "$0")/.."
tools/venv.sh
tools/venv.sh 4.5
echo "tools/test.sh: ruff check (ruff.toml)"
.venv/bin/ruff check .
status=0
for venv in .venv .venv-4.5; do
    echo "tools/test.sh: $venv ($("$venv/bin/python" -c 'import importlib.metadata as m; print("bpy", m.version("bpy"))'))"
    code=0
    "$venv/bin/python" -m pytest -q "$@" || code=$?
    if [ "$code" -ne 0 ] && { [ "$status" -eq 0 ] || [ "$status" -eq 5 ]; }; then
        status=$code
    fi
done
exit "$status"
