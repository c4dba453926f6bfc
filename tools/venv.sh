#!/usr/bin/env bash
# Make (or reuse) the project's virtual environment in .venv, with pip's cache in .cache/pip.
# A venv is reused when it was completed for the current requirements.txt; a second run costs seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3.11}
stamp=".venv/.complete-$(sha256sum requirements.txt | cut -c1-16)"
if [ ! -f "$stamp" ]; then
    if ! command -v "$python" >/dev/null; then
        echo "tools/venv.sh: $python not found; bpy 5.0.1 needs Python 3.11 (set PYTHON=...)" >&2
        exit 1
    fi
    rm -rf .venv
    "$python" -m venv .venv
    export PIP_CACHE_DIR="$PWD/.cache/pip"
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -r requirements.txt
    touch "$stamp"
fi
