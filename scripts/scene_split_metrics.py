"""IR / FMR / RR (mean over pairs) of the named scenes against the rest, for evaluated runs.

    python scripts/scene_split_metrics.py --scenes room14,room15 RUN/occlusion-0.00 [RUN2/occlusion-0.00 ...]

For the synthetic-train card: rooms 14 and 15 are never seen in training, the other rooms' test
pairs come from their unseen 4th sequences (reports/teacher_cpu.md's seen / unseen columns). Reads
the newest one-RANSAC-order OpenCV evaluation of each run (as scripts/scaling_table.py does).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from scaling_table import eval_summary, subset_means


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--scenes", required=True, help="comma-separated scene names, e.g. room14,room15")
    a = ap.parse_args(argv)
    named = set(a.scenes.split(","))
    print("| run | named scenes: pairs, IR / FMR / RR | other scenes: pairs, IR / FMR / RR |")
    print("|---|---|---|")
    for run in a.runs:
        summary, eval_dir = eval_summary(run)
        if summary is None:
            raise SystemExit(f"{run}: no evaluation with one RANSAC order (run `i2pbench eval` first)")
        rows = list(csv.DictReader(open(eval_dir / "results.csv")))
        cells = [subset_means(rows, lambda r: r["scene"] in named), subset_means(rows, lambda r: r["scene"] not in named)]
        print(f"| {run} | " + " | ".join(f"{c['pairs']}, {c['ir']:.1f} / {c['fmr']:.1f} / {c['rr']:.1f}" for c in cells) + " |")


if __name__ == "__main__":
    main()
