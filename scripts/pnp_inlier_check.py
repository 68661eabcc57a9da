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

``--consensus`` adds a second table: per outcome (registered / near miss / far off, by the pose
RMSE of the same PnP run), the median number of correspondences within the reprojection threshold
under the ground-truth pose and under the estimated pose, and the share of pairs where the estimated
pose has more. If the estimated pose nearly always has more, RANSAC did find the best-supported pose
and the matches themselves point to a wrong one: neither the solver nor its seed is the lever.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from i2pbench.evaluate import evaluate_pair
from i2pbench.geometry import project_points, transform_points
from i2pbench.loader import PreparedPairs
from i2pbench.metrics import correspondence_residuals_m, rmse_m
from i2pbench.pose import solve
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


def predicted_pairs(run: Path):
    """The evaluation settings of ``run`` and, for each pair with a cached prediction, (scene,
    correspondences, pair, target). Failed or missing predictions are skipped: ``evaluate`` counts
    them, there is nothing to rerun here."""
    summary, _ = eval_summary(run)
    if summary is None:
        raise SystemExit(f"{run}: no one-order OpenCV evaluation (run `i2pbench evaluate --run {run}` first)")
    cfg = json.loads((run / "run.json").read_text())["config"]
    pairs = PreparedPairs(cfg["data"], cfg["split"], cfg["occlusion"])

    def rows():
        for k, meta in enumerate(pairs.rows):
            path = run / "predictions" / f"{meta['pair_id']}.npz"
            if path.is_file():
                corr, _ = load_prediction(path)
                yield (meta["scene"], corr, *pairs.load(k))
    return summary["settings"], rows()


def consensus(pixels: np.ndarray, points: np.ndarray, intrinsics, cam_from_cloud: np.ndarray,
              threshold_px: float) -> int:
    """How many of the (N, 2) pixel / (N, 3) cloud-point correspondences a pose explains: reprojection
    error below ``threshold_px`` (points behind the camera never count)."""
    xy, in_front = project_points(transform_points(cam_from_cloud, points.astype(np.float64)), intrinsics)
    return int(((np.linalg.norm(xy - pixels, axis=1) < threshold_px) & in_front).sum())


def consensus_table(run: Path) -> dict:
    """{outcome: {"pairs", "gt", "est", "est_more"}}: median consensus under the ground-truth and the
    estimated pose (the protocol's PnP, one order) and the % of pairs where the estimate has more."""
    s, predicted = predicted_pairs(run)
    rows: dict[str, list[tuple[int, int]]] = {"registered": [], "near miss": [], "far off": []}
    for _, corr, pair, target in predicted:
        pose = solve(s["solver"], corr.pixels, corr.points, pair.intrinsics, seed=0,
                     reprojection_px=s["pnp_reprojection_px"], max_iterations=s["pnp_max_iterations"],
                     confidence=s["pnp_confidence"])
        if not pose.success:
            continue   # no pose: nothing to compare
        e = rmse_m(pair.points, target.cam_from_cloud, pose.cam_from_cloud)
        outcome = ("registered" if e < s["rmse_threshold_m"] else
                   "near miss" if e < 2 * s["rmse_threshold_m"] else "far off")
        t = s["pnp_reprojection_px"]
        rows[outcome].append((consensus(corr.pixels, corr.points, pair.intrinsics, target.cam_from_cloud, t),
                              consensus(corr.pixels, corr.points, pair.intrinsics, pose.cam_from_cloud, t)))
    out = {}
    for name, r in rows.items():
        a = np.array(r, float).reshape(-1, 2)
        out[name] = {"pairs": len(a), "gt": float(np.median(a[:, 0])) if len(a) else float("nan"),
                     "est": float(np.median(a[:, 1])) if len(a) else float("nan"),
                     "est_more": 100.0 * float(np.mean(a[:, 1] > a[:, 0])) if len(a) else float("nan")}
    return out


def check(run: Path) -> dict:
    """{subset: {"pairs": n, "rr_pairs": %, "rr_scenes": %}} over the run's pairs with a prediction."""
    s, predicted = predicted_pairs(run)
    hits: dict[str, list[tuple[str, bool]]] = {name: [] for name, _ in SUBSETS}
    for scene, corr, pair, target in predicted:
        res = correspondence_residuals_m(corr.pixels, corr.points, target.depth, pair.intrinsics,
                                         target.cam_from_cloud)
        for name, limit in SUBSETS:
            if limit is None:   # the matcher's own ranking; ties at the median are kept
                keep = corr.scores >= np.median(corr.scores) if len(res) else np.zeros(0, bool)
            else:
                keep = np.ones(len(res), bool) if np.isinf(limit) else res < limit
            hits[name].append((scene, registered(corr.pixels[keep], corr.points[keep], pair, target, s)))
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
    ap.add_argument("--consensus", action="store_true", help="also the ground-truth vs estimated pose consensus table")
    args = ap.parse_args()
    for run in args.runs:
        print(f"\n{run}\n| PnP input | pairs | RR, mean over pairs % | RR, mean over scenes % |\n|---|---|---|---|")
        for name, m in check(run).items():
            print(f"| {name} | {m['pairs']} | {m['rr_pairs']:.1f} | {m['rr_scenes']:.1f} |")
        if args.consensus:
            print("\n| outcome (one PnP order) | pairs | median consensus, GT pose | median consensus, estimated pose "
                  "| estimated pose has more, % of pairs |\n|---|---|---|---|---|")
            for name, m in consensus_table(run).items():
                print(f"| {name} | {m['pairs']} | {m['gt']:.0f} | {m['est']:.0f} | {m['est_more']:.0f} |")


if __name__ == "__main__":
    main()
