#!/usr/bin/env bash
# Set everything up, then run the main job on the built-in synthetic benchmark: render procedural
# rooms in the 7-Scenes layout, build fragments and pairs, save a contact sheet, evaluate the shipped
# CPU-preset teacher checkpoint on the synthetic test split and write its LaTeX tables and figures.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
I=.venv/bin/i2pbench
$I prepare synthetic --out data/synthetic --figures reports/figures "$@"
$I eval --matcher teacher --checkpoint checkpoints/teacher-cpu-synthetic-train.pt --data data/synthetic \
    --out runs/demo-teacher-synthetic-train
$I report --results runs/demo-teacher-synthetic-train:teacher-cpu --out reports/demo
echo "[demo] outputs: data/synthetic/summary.json, reports/figures/synthetic_contact_sheet.png,"
echo "[demo]          runs/demo-teacher-synthetic-train/ (predictions, results.csv), reports/demo/ (tables *.tex, figures *.png)"
