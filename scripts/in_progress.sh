#!/usr/bin/env bash
# Carry unfinished trainings from one machine to the next through the repository.
#
#   bash scripts/in_progress.sh save runs/EXPERIMENT/ARM-sSEED ...   # copy their resume state in
#   bash scripts/in_progress.sh restore                              # copy every saved run back out
#   bash scripts/in_progress.sh list                                 # saved runs and their steps
#
# A run folder's resume state is checkpoint.pt (model, optimiser, scheduler, step), run.json and
# train_log.csv; `save` copies them to checkpoints/in-progress/EXPERIMENT/ARM-sSEED/ (commit them),
# `restore` copies them back to runs/EXPERIMENT/ARM-sSEED/ unless that folder already holds a
# checkpoint at the same or a later step, so the trainer (`i2pbench train ... --resume`, or
# `i2pbench experiment run`, which resumes by itself) continues where the saved run stopped.
# Delete a saved run once its training has finished and its model is shipped.
set -euo pipefail
cd "$(dirname "$0")/.."
store="checkpoints/in-progress"
files=(checkpoint.pt run.json train_log.csv)

# last step written to a train_log.csv (0 when there is none)
last_step() { [ -f "$1" ] && tail -n 1 "$1" | cut -d, -f1 | grep -E '^[0-9]+$' || echo 0; }

case "${1:-}" in
save)
    shift
    [ $# -gt 0 ] || { echo "usage: $0 save runs/EXPERIMENT/ARM-sSEED ..." >&2; exit 2; }
    for run in "$@"; do
        run="${run%/}"
        case "$run" in runs/*/*) ;; *) echo "$run: not a runs/EXPERIMENT/ARM folder" >&2; exit 2 ;; esac
        for f in "${files[@]}"; do
            [ -f "$run/$f" ] || { echo "$run/$f: missing (has the run written its first checkpoint?)" >&2; exit 1; }
        done
        dest="$store/${run#runs/}"
        mkdir -p "$dest"
        # the checkpoint is written atomically by the trainer; copy it first, then the log, so the
        # log never holds fewer rows than the checkpoint says (the trainer trims extra rows)
        for f in "${files[@]}"; do cp "$run/$f" "$dest/$f.tmp$$" && mv "$dest/$f.tmp$$" "$dest/$f"; done
        echo "saved $run (log at step $(last_step "$dest/train_log.csv")) -> $dest"
    done
    ;;
restore)
    [ -d "$store" ] || { echo "nothing saved in $store"; exit 0; }
    find "$store" -name checkpoint.pt | sort | while read -r ck; do
        saved="$(dirname "$ck")"
        run="runs/${saved#"$store"/}"
        if [ -f "$run/checkpoint.pt" ] && [ "$(last_step "$run/train_log.csv")" -ge "$(last_step "$saved/train_log.csv")" ]; then
            echo "kept $run (at step $(last_step "$run/train_log.csv"), saved copy at $(last_step "$saved/train_log.csv"))"
            continue
        fi
        mkdir -p "$run"
        for f in "${files[@]}"; do cp "$saved/$f" "$run/$f"; done
        echo "restored $run at step $(last_step "$run/train_log.csv")"
    done
    ;;
list)
    [ -d "$store" ] || exit 0
    find "$store" -name checkpoint.pt | sort | while read -r ck; do
        echo "$(dirname "$ck"): step $(last_step "$(dirname "$ck")/train_log.csv")"
    done
    ;;
*)
    sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
