#!/usr/bin/env bash
# Make (or reuse) one of the project's virtual environments, with pip's cache in .cache/pip:
#   tools/venv.sh       .venv      from requirements.txt      (bpy 5.0.1, Blender 5.0)
#   tools/venv.sh 4.5   .venv-4.5  from requirements-4.5.txt  (bpy 4.5.x, Blender 4.5 LTS)
# A venv is reused when it was completed for its current requirements file; a second run costs seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in
    "") venv=.venv requirements=requirements.txt ;;
    4.5) venv=.venv-4.5 requirements=requirements-4.5.txt ;;
    *) echo "tools/venv.sh: unknown venv '$1' (none for .venv, or 4.5 for .venv-4.5)" >&2; exit 2 ;;
esac
python=${PYTHON:-python3.11}
stamp="$venv/.complete-$(sha256sum "$requirements" | cut -c1-16)"
if [ ! -f "$stamp" ]; then
    if ! command -v "$python" >/dev/null; then
        echo "tools/venv.sh: $python not found; the bpy module needs Python 3.11 (set PYTHON=...)" >&2
        exit 1
    fi
    rm -rf "$venv"
    "$python" -m venv "$venv"
    export PIP_CACHE_DIR="$PWD/.cache/pip"
    "$venv/bin/python" -m pip install --quiet --upgrade pip
    "$venv/bin/python" -m pip install --quiet -r "$requirements"
    touch "$stamp"
fi
