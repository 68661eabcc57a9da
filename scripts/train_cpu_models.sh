#!/usr/bin/env bash
# The CPU-preset models shipped in checkpoints/ and the results in reports/teacher_cpu.md and
# reports/teamatch_cpu.md: every command that made them, in order. 2 cores, torch threads 2.
# Needs data/synthetic (`i2pbench prepare synthetic --out data/synthetic`) and data/7scenes-mini
# (see scripts/example_reports.sh). About 2 h 40 min of CPU in all.
set -euo pipefail
cd "$(dirname "$0")/.."
I=.venv/bin/i2pbench
P=.venv/bin/python
OCC=0.2,0.4,0.6

# teacher, synthetic: 40 epochs x 24 pairs = 960 steps, then resumed to 1,400 (the 30-minute budget)
$I train teacher --data data/synthetic --preset cpu --out runs/teacher-cpu-synthetic --threads 2
mkdir -p runs/teacher-cpu-synthetic-960 && cp runs/teacher-cpu-synthetic/model.pt runs/teacher-cpu-synthetic-960/
$I train teacher --data data/synthetic --preset cpu --out runs/teacher-cpu-synthetic --threads 2 --max-steps 1400 --resume
$P -m i2pbench_matchers.matr.teacher ship runs/teacher-cpu-synthetic/model.pt checkpoints/teacher-cpu-synthetic.pt
$I eval --matcher teacher --checkpoint checkpoints/teacher-cpu-synthetic.pt --data data/synthetic \
    --out runs/eval-teacher-cpu-synthetic --occlusion $OCC
$I report --results runs/eval-teacher-cpu-synthetic:teacher-cpu --out reports/teacher_cpu/synthetic
$I plot-training --run runs/teacher-cpu-synthetic:teacher --out reports/figures/teacher_cpu_synthetic_curves.png

# teacher, 7scenes-mini (109 train pairs; no val sequence, so validation watches train pairs)
$I train teacher --data data/7scenes-mini --preset cpu --out runs/teacher-cpu-mini --threads 2 --epochs 6 --val-every 2
$P -m i2pbench_matchers.matr.teacher ship runs/teacher-cpu-mini/model.pt checkpoints/teacher-cpu-7scenes-mini.pt
$I eval --matcher teacher --checkpoint checkpoints/teacher-cpu-7scenes-mini.pt --data data/7scenes-mini \
    --out runs/eval-teacher-cpu-mini --occlusion $OCC
$I report --results runs/eval-teacher-cpu-mini:teacher-cpu --out reports/teacher_cpu/7scenes-mini
$I plot-training --run runs/teacher-cpu-mini:teacher --out reports/figures/teacher_cpu_mini_curves.png

# teacher vs TeaMatch (reports/teamatch_cpu.md): from scratch and fine-tuned, both benchmarks
bash scripts/teamatch_comparison.sh

# diagnostics quoted in reports/teacher_cpu.md
$P -m i2pbench_matchers.matr.bench overfit --data data/synthetic --lr 1e-3 --steps 60
$P -m i2pbench_matchers.matr.bench overfit --data data/synthetic --lr 1e-4 --steps 100
