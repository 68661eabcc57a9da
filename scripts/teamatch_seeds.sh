#!/usr/bin/env bash
# Issue 11's comparison on a teacher that registers: the shipped q5 teacher fine-tuned for the
# same number of steps on the same data, once as the teacher (its own loss) and once with TeaMatch
# (teacher loss + the teachability regulariser), under 3 training seeds each (same initial weights,
# same data order per seed). Each model is evaluated on the 7scenes-mini test split with the
# occlusion sweep, and the report gives mean +- std over seeds and table_delta.tex: TeaMatch minus
# teacher with paired bootstrap 95 % intervals over pairs and seeds, per occlusion level.
#
#   bash scripts/teamatch_seeds.sh                   # STEPS=500 per run: ~6 x 7 min + 6 x 3.5 min eval on 2 cores
#   STEPS=1000 SEEDS="1 2 3 4 5" bash scripts/teamatch_seeds.sh
#   ABLATIONS=1 bash scripts/teamatch_seeds.sh       # also one seed of each ablation row (Tables 4-6, literal reading)
#   THREADS=1 bash scripts/teamatch_seeds.sh         # 1 torch thread (training and evaluation), to share 2 cores with
#                                                    # another 1-thread run
#   STEPS=300 THREADS=1 bash scripts/teamatch_seeds.sh   # what reports/teamatch_cpu.md ran: 70 min beside another run
#   INIT=... LR=1e-5 TAG=lr1e-5 bash scripts/teamatch_seeds.sh  # another start / learning rate; TAG names the folders
#   TRAIN_DATA=data/synthetic-train TEST_DATA=data/synthetic-train NAME=synthetic-train INIT=... bash scripts/teamatch_seeds.sh
#
# Needs data/7scenes-mini and data/7scenes-mini-q5 (scripts/train_cpu_models.sh prepares them), or
# the TRAIN_DATA / TEST_DATA folders named.
# A killed run of this script resumes: training continues from its last checkpoint, evaluation
# skips finished pairs, and finished runs are not redone.
set -euo pipefail
cd "$(dirname "$0")/.."
I=.venv/bin/i2pbench
STEPS=${STEPS:-500}
SEEDS=${SEEDS:-"1 2 3"}
THREADS=${THREADS:-2}
export OMP_NUM_THREADS=$THREADS   # evaluation takes torch's default thread count from it
INIT=${INIT:-checkpoints/teacher-cpu-7scenes-mini-q5-11k.pt}
LR=${LR:-0}                            # 0 = the preset's learning rate (1e-4 for cpu)
PRECISION=${PRECISION:-fp32}
TRAIN_DATA=${TRAIN_DATA:-data/7scenes-mini-q5}
TEST_DATA=${TEST_DATA:-data/7scenes-mini}
NAME=${NAME:-7scenes-mini}             # report folder: reports/teamatch_cpu/$NAME-seeds-$STEPS[-$TAG]
SUFFIX=${TAG:+-$TAG}
R=runs/teamatch-seeds-$STEPS$([ "$NAME" = 7scenes-mini ] || echo "-$NAME")$SUFFIX
OUT=reports/teamatch_cpu/$NAME-seeds-$STEPS$SUFFIX
COMMON=(--data "$TRAIN_DATA" --preset cpu --init "$INIT" --max-steps "$STEPS" --threads "$THREADS" --workers 0
        --val-pairs 0 --param photometric=0.5 --lr "$LR" --precision "$PRECISION")

train() {  # train MATCHER OUT ARGS...: a fresh run, or the rest of a killed one (a finished one is a no-op)
    local name=$1 out=$2; shift 2
    if [ -f "$out/checkpoint.pt" ]; then $I train "$name" --out "$out" "${COMMON[@]}" "$@" --resume
    else $I train "$name" --out "$out" "${COMMON[@]}" "$@"; fi
}

results=()
for seed in $SEEDS; do
    for m in teacher teamatch; do
        train $m $R/$m-s$seed --seed $seed
        $I eval --matcher $m --checkpoint $R/$m-s$seed/model.pt --data "$TEST_DATA" \
            --out $R/eval-$m-s$seed --occlusion 0.2,0.4,0.6
        label=$([ $m = teacher ] && echo "teacher +FT" || echo "TeaMatch +FT")
        results+=(--results "$R/eval-$m-s$seed:$label")
    done
done
$I report "${results[@]}" --delta-against "teacher +FT" --out $OUT
$I plot-training --run "$R/teacher-s$(echo $SEEDS | cut -d' ' -f1):teacher +FT" \
    --run "$R/teamatch-s$(echo $SEEDS | cut -d' ' -f1):TeaMatch +FT" --out $OUT/curves.png --smooth 20

if [ "${ABLATIONS:-0}" = 1 ]; then   # one seed each: loss terms, split strategy, degradations, literal reading
    seed=$(echo $SEEDS | cut -d' ' -f1)
    ab=(--results "$R/eval-teacher-s$seed:teacher +FT" --results "$R/eval-teamatch-s$seed:TeaMatch +FT")
    for a in losses=corr losses=corr+inlier losses=corr+pose split=none split=random modes=none modes=image \
             modes=geometry modes=context modes=lowrank reading=literal; do
        tag=${a//[=+]/-}
        train teamatch $R/teamatch-$tag-s$seed --seed $seed --ablation $a
        $I eval --matcher teamatch --checkpoint $R/teamatch-$tag-s$seed/model.pt --data "$TEST_DATA" \
            --out $R/eval-teamatch-$tag-s$seed --occlusion 0.2,0.4,0.6
        ab+=(--results "$R/eval-teamatch-$tag-s$seed:TeaMatch $a")
    done
    $I report "${ab[@]}" --delta-against "TeaMatch +FT" --out $OUT/ablations
fi
