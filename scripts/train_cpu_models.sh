#!/usr/bin/env bash
# The CPU-preset models shipped in checkpoints/ and the tables in reports/teacher_cpu/ and
# reports/teamatch_cpu/: every command that made them, in order. 2 cores, torch threads 2.
# Needs data/synthetic (`i2pbench prepare synthetic --out data/synthetic`) and, for the real mini
# benchmark, data/7scenes-mini (see scripts/example_reports.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
I=.venv/bin/i2pbench
OCC=0.2,0.4,0.6

# teacher, synthetic: 40 epochs x 24 pairs = 960 steps, then resumed to 1,400 (the 30-minute budget)
$I train teacher --data data/synthetic --preset cpu --out runs/teacher-cpu-synthetic --threads 2
$I train teacher --data data/synthetic --preset cpu --out runs/teacher-cpu-synthetic --threads 2 --max-steps 1400 --resume
$I eval --matcher teacher --checkpoint runs/teacher-cpu-synthetic/model.pt --data data/synthetic \
    --out runs/eval-teacher-cpu-synthetic --occlusion $OCC
$I plot-training --run runs/teacher-cpu-synthetic:teacher --out reports/figures/teacher_cpu_synthetic_curves.png

# teacher, 7scenes-mini (trained on its 109 train pairs; no val sequence, so validation watches train pairs)
$I train teacher --data data/7scenes-mini --preset cpu --out runs/teacher-cpu-mini --threads 2 --epochs 6 --val-every 2
$I eval --matcher teacher --checkpoint runs/teacher-cpu-mini/model.pt --data data/7scenes-mini \
    --out runs/eval-teacher-cpu-mini --occlusion $OCC
$I plot-training --run runs/teacher-cpu-mini:teacher --out reports/figures/teacher_cpu_mini_curves.png

$I report --results runs/eval-teacher-cpu-synthetic:teacher-cpu --out reports/teacher_cpu/synthetic
$I report --results runs/eval-teacher-cpu-mini:teacher-cpu --out reports/teacher_cpu/7scenes-mini

# shipped copies (float16 weights; evaluation of the shipped files reproduces the tables above)
python_=.venv/bin/python
$python_ -m i2pbench_matchers.matr.teacher ship runs/teacher-cpu-synthetic/model.pt checkpoints/teacher-cpu-synthetic.pt
$python_ -m i2pbench_matchers.matr.teacher ship runs/teacher-cpu-mini/model.pt checkpoints/teacher-cpu-7scenes-mini.pt
