"""Is RR limited by the outliers or by the inliers? The protocol's PnP-RANSAC rerun on subsets.

    python scripts/pnp_inlier_check.py runs/eval-teacher-cpu-synthetic-train-14k-lr/occlusion-0.00 [...]

For each run (an ``i2pbench eval`` level folder) and each pair with a prediction, the cached
correspondences are split by their ground-truth residual (the IR rule: the GT-moved point against
its pixel back-projected with the query depth) and the protocol's PnP (solver, reprojection
threshold, iterations, confidence from the newest one-order OpenCV evaluation's settings) is run on

- ``all``: every correspondence (what ``evaluate`` does; a check that this script reproduces it),
- ``inliers < 5 cm``: only the correspondences the IR counts (an oracle outlier filter),
- ``inliers < 2 cm``: only the tighter ones,
- ``top half by score``: the half the matcher itself scores highest (no ground truth: does the
  matcher's confidence rank its inliers first?).

If RR on the inliers is far above RR on all, RANSAC is misled by the outliers (a better filter or
score-guided sampling is the lever); if it stays low, the inliers themselves are too imprecise
(finer matching is the lever). Prints RR (mean over pairs and, as the protocol's headline, over
scenes) per subset. A diagnostic with ground truth: never a matcher's result.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from i2pbench.evaluate import evaluate_pair
from i2pbench.loader import PreparedPairs
from i2pbench.metrics import correspondence_residuals_m
from i2pbench.predict import load_prediction
from i2pbench.results_schema import headline_mean
from i2pbench.types import Correspondences
from scaling_table import eval_summary

SUBSETS = (("all", np.inf), ("inliers < 5 cm", 0.05), ("inliers < 2 cm", 0.02), ("top half by score", None))


def registered(pixels: np.ndarray, points: np.ndarray, pair, target, s: dict) -> bool:
    """The protocol's registration test on one correspondence set: ``evaluate``'s own per-pair
    code (``evaluate_pair``, one PnP order), so the subsets are judged exactly as the full set is."""
    subset = Correspondences(pixels, points, np.zeros(len(pixels), np.float32))
    return evaluate_pair(subset, pair, target, s | {"ransac_seeds": 1})["rr"] > 0


def check(run: Path) -> dict:
    """{subset: {"pairs": n, "rr_pairs": %, "rr_scenes": %}} over the run's pairs with a prediction."""
    summary, _ = eval_summary(run)
    if summary is None:
        raise SystemExit(f"{run}: no one-order OpenCV evaluation (run `i2pbench evaluate --run {run}` first)")
    s = summary["settings"]
    cfg = json.loads((run / "run.json").read_text())["config"]
    pairs = PreparedPairs(cfg["data"], cfg["split"], cfg["occlusion"])
    hits: dict[str, list[tuple[str, bool]]] = {name: [] for name, _ in SUBSETS}
    for k, meta in enumerate(pairs.rows):
        path = run / "predictions" / f"{meta['pair_id']}.npz"
        if not path.is_file():
            continue   # failed or missing predictions: evaluate counts them, nothing to rerun here
        corr, _ = load_prediction(path)
        pair, target = pairs.load(k)
        res = correspondence_residuals_m(corr.pixels, corr.points, target.depth, pair.intrinsics,
                                         target.cam_from_cloud)
        for name, limit in SUBSETS:
            if limit is None:   # the matcher's own ranking; ties at the median are kept
                keep = corr.scores >= np.median(corr.scores) if len(res) else np.zeros(0, bool)
            else:
                keep = np.ones(len(res), bool) if np.isinf(limit) else res < limit
            hits[name].append((meta["scene"], registered(corr.pixels[keep], corr.points[keep], pair, target, s)))
    out = {}
    for name, rows in hits.items():
        counts = {sc: sum(1 for s_, _ in rows if s_ == sc) for sc, _ in rows}
        rr = {sc: float(np.mean([ok for s_, ok in rows if s_ == sc])) for sc in counts}
        # the results' own headline rule (results_schema.headline_mean), both ways
        out[name] = {"pairs": len(rows),
                     "rr_pairs": 100.0 * headline_mean(rr, counts, "mean-over-pairs") if rows else float("nan"),
                     "rr_scenes": 100.0 * headline_mean(rr, counts, "mean-over-scenes") if rows else float("nan")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    for run in args.runs:
        print(f"\n{run}\n| PnP input | pairs | RR, mean over pairs % | RR, mean over scenes % |\n|---|---|---|---|")
        for name, m in check(run).items():
            print(f"| {name} | {m['pairs']} | {m['rr_pairs']:.1f} | {m['rr_scenes']:.1f} |")


if __name__ == "__main__":
    main()
