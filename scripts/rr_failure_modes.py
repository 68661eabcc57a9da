"""Why pairs do not register: the pose error of the unregistered pairs of an eval run, bucketed.

    python scripts/rr_failure_modes.py runs/eval-teacher-cpu-synthetic-train-lr/occlusion-0.00 [...]

For each run (an ``i2pbench eval`` level folder; its newest one-RANSAC-order OpenCV evaluation, as
scripts/scaling_table.py and scene_split_metrics.py read) prints, over pairs:
how many register, and of the others how many are near misses (RMSE under 2x the protocol's
threshold: a slightly better pose would count), how many are far off, and how many got no pose at
all (PnP failed or too few correspondences), each with the median IR and correspondence count of
its bucket. Read from ``results.csv`` and the threshold in ``summary.json``; nothing is recomputed.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pandas as pd
from scaling_table import eval_summary


def buckets(results: pd.DataFrame, rmse_threshold_m: float) -> list[tuple[str, pd.DataFrame]]:
    """The pairs split by outcome: registered, near miss (RMSE < 2x threshold), far off, no pose.

    ``results``: rows of results.csv (``rr`` in [0, 1], ``rmse_m`` the median RMSE over RANSAC
    repeats in metres, NaN where no repeat gave a pose)."""
    reg = results["rr"] > 0
    no_pose = ~reg & results["rmse_m"].isna()
    near = ~reg & ~no_pose & (results["rmse_m"] < 2 * rmse_threshold_m)
    far = ~reg & ~no_pose & ~near
    return [("registered", results[reg]), (f"near miss (RMSE < {2 * rmse_threshold_m:.2f} m)", results[near]),
            ("far off", results[far]), ("no pose", results[no_pose])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    for run in args.runs:
        summary, ev = eval_summary(run)
        if summary is None:
            raise SystemExit(f"{run}: no evaluation with one RANSAC order (run `i2pbench eval` first)")
        res = pd.read_csv(ev / "results.csv")
        thr = float(summary["settings"]["rmse_threshold_m"])
        print(f"\n{ev} ({len(res)} pairs, RMSE threshold {thr:g} m)")
        print("| outcome | pairs | % | median IR, % | median correspondences | median RMSE, m |")
        print("|---|---|---|---|---|---|")
        for name, g in buckets(res, thr):
            med = lambda c: g[c].median() if len(g) else math.nan  # noqa: E731
            print(f"| {name} | {len(g)} | {100 * len(g) / max(len(res), 1):.1f} | {100 * med('ir'):.1f} | "
                  f"{med('n_corr'):.0f} | {med('rmse_m'):.3f} |")


if __name__ == "__main__":
    main()
