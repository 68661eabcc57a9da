"""``compare``: is B better than A, or is it noise? Paired per-pair differences with bootstrap CIs.

Both sides are evaluated runs (one per training seed, or one each) on the same pairs. Per pair,
each side's metric is averaged over its seeds; the difference B - A is then averaged over pairs,
and its 95 % interval comes from a bootstrap over pairs (pairs resampled with replacement; with
several seeds on both sides, seeds are resampled inside each bootstrap replicate as well, so the
interval covers training-seed noise too). RR's RANSAC-seed spread (``--ransac-seeds`` at
evaluation) is reported beside it. Metrics: the schema's compared columns
(:data:`i2pbench.results_schema.COMPARED`: IR, FMR, PIR, RR), PIR only when both sides have it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .entries import ReportError, check_protocols, find_entries
from .results_schema import COMPARED


class CompareError(ValueError):
    pass


@dataclass
class Side:
    label: str
    tables: list          # one pandas DataFrame (results.csv) per seed run, indexed by pair_id
    evals: list[Path]


def load_side(runs: list[Path], label: str, evaluation: dict[str, str] | None = None) -> Side:
    import pandas as pd


    entries = [e for r in runs for e in find_entries(Path(r), evaluation=evaluation)]
    levels = {e.occlusion for e in entries}
    if len(levels) > 1:
        raise CompareError(f"{label}: give one occlusion level per run (found {sorted(levels)}); "
                           "pass RUN/occlusion-0.20 etc.")
    check_protocols(entries)
    tables = [pd.read_csv(e.eval_dir / "results.csv").set_index("pair_id") for e in entries]
    return Side(label, tables, [e.eval_dir for e in entries])


def _per_pair(side: Side, metric: str, pairs) -> np.ndarray:
    """(seeds, pairs) values of ``metric``."""
    return np.stack([t.loc[pairs, metric].to_numpy(np.float64) for t in side.tables])


def _comparable(metric: str, a: Side, b: Side, common: list, out: dict) -> bool:
    """Whether ``metric`` is compared. A metric every pair has a value of is; one a side has no
    value of at all (PIR of a matcher without patch pairs) is left out and listed in
    ``out["not_compared"]``; any other missing value (evaluate writes failed pairs as 0, so NaN in
    IR, FMR or RR means an edited or damaged results.csv) is refused, naming the file and pair.
    """
    optional = metric == "pir"
    for side in (a, b):
        for table, ev in zip(side.tables, side.evals):
            if metric not in table.columns:
                if optional:
                    out.setdefault("not_compared", {})[metric] = f"{side.label}: {ev / 'results.csv'} has no {metric}"
                    return False
                raise CompareError(f"{ev / 'results.csv'}: no {metric} column")
            values = table.loc[common, metric]
            if optional and values.isna().all():
                out.setdefault("not_compared", {})[metric] = f"{side.label} has no {metric.upper()} (no patch pairs)"
                return False
            if values.isna().any():
                pid = values.index[values.isna().to_numpy()][0]
                raise CompareError(f"{ev / 'results.csv'}: {metric} is missing (NaN) for pair {pid} and "
                                   f"{int(values.isna().sum()) - 1} other(s); re-run `i2pbench evaluate` on the run")
    return True


def compare(a_runs: list[Path], b_runs: list[Path], boot: int = 2000, seed: int = 0,
            labels: tuple[str, str] = ("A", "B"), evaluation: dict[str, str] | None = None) -> dict:
    """Paired differences B - A per metric: mean, 95 % bootstrap interval, and per-side means.

    Raises:
        CompareError: the sides were evaluated on different protocols / splits / folders, or share
            no pair.
    """

    try:
        a, b = load_side(a_runs, labels[0], evaluation), load_side(b_runs, labels[1], evaluation)
        check_protocols([e for r in list(a_runs) + list(b_runs) for e in find_entries(Path(r), evaluation=evaluation)])
    except ReportError as exc:
        raise CompareError(str(exc)) from None
    ids = [set(t.index) for t in a.tables + b.tables]
    common = sorted(set.intersection(*ids))
    if not common:
        raise CompareError("the two sides share no pair_id")
    rng = np.random.default_rng(seed)
    n = len(common)
    out = {"pairs": n, "seeds": {labels[0]: len(a.tables), labels[1]: len(b.tables)},
           "pairs_not_in_every_run": len(set.union(*ids)) - n,
           "metrics": {}}
    for metric in COMPARED:
        if not _comparable(metric, a, b, common, out):
            continue
        va, vb = _per_pair(a, metric, common), _per_pair(b, metric, common)     # (seeds, pairs)
        delta = vb.mean(0) - va.mean(0)
        reps = np.empty(boot)
        for k in range(boot):
            idx = rng.integers(0, n, n)
            sa = rng.integers(0, len(va), len(va))
            sb = rng.integers(0, len(vb), len(vb))
            reps[k] = vb[sb][:, idx].mean() - va[sa][:, idx].mean()
        lo, hi = np.percentile(reps, [2.5, 97.5])
        out["metrics"][metric] = {
            labels[0]: float(va.mean()), labels[1]: float(vb.mean()), "delta": float(delta.mean()),
            "ci95": [float(lo), float(hi)],
            "seed_std": {labels[0]: float(va.mean(1).std()), labels[1]: float(vb.mean(1).std())},
        }
    for side, runs in ((a, labels[0]), (b, labels[1])):
        if all("rr_std" in t.columns for t in side.tables):
            out.setdefault("rr_ransac_std", {})[runs] = float(np.mean([t.loc[common, "rr_std"].mean()
                                                                        for t in side.tables]))
    return out
