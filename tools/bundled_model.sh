#!/usr/bin/env bash
# Remake the bundled model, assets/model.onnx, from the project's own
# generated sparring session (15 minutes, seed 0): hidden 256 and a grid of 4 directions x 2
# thrust levels (8 weight sets) keep the file under 8 MB and a step's cost that of 8 sets.
set -euo pipefail
cd "$(dirname "$0")/.."
tools/venv.sh
work=${1:-build/bundled}
mkdir -p "$work"
.venv/bin/python -m swordblock_addon sample --minutes 15 --seed 0 --dataset "$work/session.npz"
.venv/bin/python -m swordblock_addon train "$work/session.npz" --out "$work/model.onnx" \
    --hidden 256 --sets 4 --levels 2 --seed 0
mkdir -p assets
cp "$work/model.onnx" assets/model.onnx
cp "$work/model.report.json" assets/model.report.json
echo "bundled model: assets/model.onnx"
