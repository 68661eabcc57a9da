"""Scaling table of a training run: test metrics of its snapshots against steps and CPU hours.

    python scripts/scaling_table.py --run runs/teacher-cpu-mini-q5 --evals runs/scaling/mini-q5 [--by-frame 400,500,600]

``--run``: the training folder (``train_log.csv``: the CPU time of the steps, i.e. the sum of the
logged step times, which include waiting for samples; validation is not counted, and a step
logged at over 10x the median, a paused process, counts as the median).
``--evals``: a folder holding one ``step-NNNNNN/occlusion-0.00`` eval run per snapshot (made by
``i2pbench eval --checkpoint RUN/snapshots/model-stepNNNNNN.pt --out EVALS/step-NNNNNN``).
RR is the reference's single PnP-RANSAC run; "RR, 5 RANSAC orders" the mean +- std over 5 shuffled
input orders (``i2pbench evaluate --run ... --ransac-seeds 5``) when that evaluation exists.
``--by-frame a,b,c``: also give the metrics (mean over pairs) of test pairs whose query frame lies in
[a, b), [b, c), ...: how far from the training frames a model still registers (the generalisation
check of reports/teacher_cpu.md). ``--offset`` adds steps trained before the run (an ``--init``).
Prints a markdown table; every number is read from the files named.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from pathlib import Path


def step_hours(train_log: Path) -> dict[int, float]:
    """Cumulative step time (hours) at each logged step.

    A step logged at more than 10x the run's median step time is one during which the process was
    stopped (SIGSTOP while tests ran beside it, a suspended machine) or waited on a checkpoint
    chunk boundary: it counts as the median, so the column is compute time, not wall time."""
    with open(train_log) as fh:
        rows = [(int(r["step"]), float(r["time_s"])) for r in csv.DictReader(fh)]
    times = sorted(t for _, t in rows)
    median = times[len(times) // 2] if times else 0.0
    out, total = {}, 0.0
    for step, t in rows:
        total += t if t <= 10 * median else median
        out[step] = total / 3600.0
    return out


def eval_summary(run: Path, ransac_seeds: int = 1) -> tuple[dict, Path] | tuple[None, None]:
    """The newest OpenCV evaluation of ``run`` made with ``ransac_seeds`` PnP input orders."""
    evals = sorted(run.glob("eval-opencv-*/summary.json"), key=lambda p: p.stat().st_mtime)
    evals = [e for e in evals if json.loads(e.read_text())["settings"]["ransac_seeds"] == ransac_seeds]
    if not evals:
        return None, None
    return json.loads(evals[-1].read_text()), evals[-1].parent


def subset_means(rows: list[dict], keep) -> dict:
    """Mean over the pairs of ``results.csv`` rows for which ``keep(row)`` holds: IR / FMR / RR in %."""
    sel = [r for r in rows if keep(r)]
    n = len(sel)
    mean = lambda k: 100.0 * sum(float(r[k]) for r in sel) / n if n else float("nan")  # noqa: E731
    return {"pairs": n, "ir": mean("ir"), "fmr": mean("fmr"), "rr": mean("rr")}


def by_frame(eval_dir: Path, edges: list[int]) -> list[dict]:
    rows = list(csv.DictReader(open(eval_dir / "results.csv")))
    frame = lambda r: int(re.search(r"-i(\d+)-", r["pair_id"]).group(1))  # noqa: E731
    return [{"frames": f"{lo}-{hi - 1}"} | subset_means(rows, lambda r: lo <= frame(r) < hi)
            for lo, hi in zip(edges[:-1], edges[1:])]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, type=Path)
    ap.add_argument("--evals", required=True, type=Path)
    ap.add_argument("--offset", type=int, default=0, help="steps trained before this run (its --init)")
    ap.add_argument("--by-frame", default="", help="query-frame bucket edges, e.g. 400,500,600")
    a = ap.parse_args(argv)
    hours = step_hours(a.run / "train_log.csv")
    edges = [int(x) for x in a.by_frame.split(",")] if a.by_frame else []
    head = "| steps | CPU h | PIR | IR | FMR | RR | RR, 5 RANSAC orders |"
    extra = ""
    if edges:
        extra = "".join(f" IR / RR frames {lo}-{hi - 1} |" for lo, hi in zip(edges[:-1], edges[1:]))
    print(head + extra)
    print("|" + "---|" * (7 + max(0, len(edges) - 1)))
    for step_dir in sorted(a.evals.glob("step-*")):
        step = int(step_dir.name.split("-")[1])
        summary, eval_dir = eval_summary(step_dir / "occlusion-0.00")
        if summary is None:
            raise SystemExit(f"{step_dir}: no evaluation with one RANSAC order (run `i2pbench eval` first)")
        m = summary.get("mean") or summary["mean_over_scenes"]
        five, _ = eval_summary(step_dir / "occlusion-0.00", 5)
        rr5 = (f"{100 * five['rr_over_ransac_seeds']['mean']:.1f} +- {100 * five['rr_over_ransac_seeds']['std']:.1f}"
               if five else "-")
        line = (f"| {step + a.offset:,} | {hours.get(step, float('nan')):.2f} | {100 * m['pir']:.1f} | "
                f"{100 * m['ir']:.1f} | {100 * m['fmr']:.1f} | {100 * m['rr']:.1f} | {rr5} |")
        for b in by_frame(eval_dir, edges) if edges else []:
            line += f" {b['ir']:.1f} / {b['rr']:.1f} ({b['pairs']}) |"
        print(line)


if __name__ == "__main__":
    main()
