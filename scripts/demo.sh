#!/usr/bin/env bash
# Set everything up, then run the main job on the built-in synthetic benchmark: render procedural
# rooms in the 7-Scenes layout, build fragments and pairs (and a contact sheet of the frames),
# evaluate the zoo's synthetic teacher and its TeaMatch twin on the test split at occlusion 0 and
# 0.5, and write their LaTeX tables (teacher vs TeaMatch, paired delta table) and figures.
# Writes only git-ignored paths: data/synthetic/ and runs/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
I=.venv/bin/i2pbench
OCC=${OCC:-0.5}   # one occlusion level beside 0: the occlusion figure's second point
$I prepare synthetic --out data/synthetic "$@"
# no --checkpoint: each matcher gets the zoo's default for the data's card (printed)
$I eval --matcher teacher --data data/synthetic --out runs/demo/teacher --occlusion "$OCC"
$I eval --matcher teamatch --data data/synthetic --out runs/demo/teamatch --occlusion "$OCC"
$I report --overwrite --results runs/demo/teacher:teacher --results runs/demo/teamatch:teamatch \
    --delta-against teacher --out runs/demo/report
echo "[demo] outputs: data/synthetic/ (pairs.jsonl, summary.json, synthetic_contact_sheet.png),"
echo "[demo]          runs/demo/{teacher,teamatch}/ (predictions, results.csv), runs/demo/report/ (tables *.tex, figures *.png)"
