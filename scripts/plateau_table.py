"""Fine recall and fine loss per 50-step window of training runs, side by side (the plateau table
of reports/teacher_cpu.md), and the first step whose 25-step running mean fine recall passes 2 %.

    python scripts/plateau_table.py runs/plateau-reference runs/plateau-warmup

Every number is read from the runs' ``train_log.csv``.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> None:
    runs = [Path(a) for a in argv]
    if not runs:
        raise SystemExit(__doc__)
    logs = {r: list(csv.DictReader(open(r / "train_log.csv"))) for r in runs}
    print("| steps | " + " | ".join(f"{r.name} fine recall % | {r.name} fine loss" for r in runs) + " |")
    print("|---|" + "---|---|" * len(runs))
    n = min(len(v) for v in logs.values())
    for lo in range(0, n, 50):
        cells = []
        for r in runs:
            rows = logs[r][lo:min(lo + 50, n)]
            cells += [f"{100 * np.mean([float(x['fine_recall']) for x in rows]):.2f}",
                      f"{np.mean([float(x['fine']) for x in rows]):.3f}"]
        print(f"| {lo + 1}-{lo + len(rows)} | " + " | ".join(cells) + " |")
    for r in runs:
        recall = np.array([float(x["fine_recall"]) for x in logs[r]])
        running = np.convolve(recall, np.ones(25) / 25, mode="valid")
        above = np.flatnonzero(running > 0.02)
        print(f"\n{r.name}: first step whose 25-step mean fine recall > 2 %: "
              f"{above[0] + 25 if len(above) else 'none'}; median step {np.median([float(x['time_s']) for x in logs[r]]):.2f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
