#!/usr/bin/env bash
# Pause / continue every running `i2pbench train` on this machine, e.g. around a test run:
#   bash scripts/training_pause.sh stop && bash scripts/test.sh; bash scripts/training_pause.sh cont
# On 2 cores anything started beside a 2-thread training run slows that run ~10x (and itself);
# stopping the run (SIGSTOP) costs it nothing but the paused time. The run's --time-budget counts
# wall time, paused time included; scripts/scaling_table.py counts a paused step as a median one.
set -euo pipefail
case "${1:-}" in
    stop) sig=STOP ;;
    cont) sig=CONT ;;
    *) echo "usage: $0 stop|cont" >&2; exit 2 ;;
esac
pids=$(pgrep -f "i2pbench(.cli)? train " || true)
if [ -z "$pids" ]; then echo "no i2pbench train process"; exit 0; fi
for p in $pids; do kill -$sig "$p"; done
echo "$sig sent to: $pids"
