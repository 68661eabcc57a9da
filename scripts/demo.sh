#!/usr/bin/env bash
# Set everything up, then run the main job on the built-in synthetic benchmark: render procedural
# rooms in the 7-Scenes layout, build fragments and pairs, save a contact sheet to reports/figures.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/i2pbench prepare synthetic --out data/synthetic --figures reports/figures "$@"
echo "[demo] outputs: data/synthetic/summary.json, data/synthetic/pairs.jsonl, reports/figures/synthetic_contact_sheet.png"
