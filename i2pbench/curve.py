"""Registration-level learning curves (``i2pbench curve``): a training run's snapshots evaluated on
a benchmark, against the CPU hours they cost.

A run trained with ``--snapshot-every N`` keeps ``snapshots/model-stepNNNNNN.pt`` (float32
exports); its ``model.pt`` is the last step. Each of them is predicted and evaluated like
``i2pbench eval`` (predictions cached in ``OUT/step-NNNNNN/occlusion-X.XX/``, so a rerun or a
longer run only evaluates what is new) and one row per step is written to ``OUT/curve.csv``:

    step, chain_steps, own_cpu_hours, cpu_hours, ir, fmr, rr, pir, model
    (metrics in %, headline mean over scenes; model: the file evaluated)

``own_cpu_hours`` is the run's summed step time through that step (``train_log.csv``'s
``time_s``), ``cpu_hours`` adds the ``--init`` chain's (:func:`i2pbench.zoo_ship.chain_cost`;
empty when the chain cannot be traced). ``OUT/curve.png`` plots IR and RR against CPU hours.
This is the figure behind "CPU hours to RR >= X": :func:`first_reaching` reads it off.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

from .zoo import ZooError, load_zoo
from .zoo_ship import chain_cost, step_seconds

_SNAPSHOT = re.compile(r"model-step(\d+)\.pt")
METRICS = ("ir", "fmr", "rr", "pir")


def snapshot_models(run: Path) -> list[tuple[int, Path]]:
    """(step, file) of the run's snapshots and its final ``model.pt``, by step (a snapshot of the
    final step stands for ``model.pt``)."""
    from .files import load_torch_file

    out = {}
    for p in sorted((run / "snapshots").glob("model-step*.pt")):
        m = _SNAPSHOT.fullmatch(p.name)
        if m:
            out[int(m.group(1))] = p
    if (run / "model.pt").is_file():
        step = int(load_torch_file(run / "model.pt", what="exported model")["trained_steps"])
        out.setdefault(step, run / "model.pt")
    return sorted(out.items())


def hours_through(run: Path) -> dict[int, float]:
    """step -> summed step time (hours) of the run's steps 1..step, from ``train_log.csv``."""
    total, out = 0.0, {}
    for step, seconds in step_seconds(run):
        total += seconds
        out[step] = total / 3600.0
    return out


def run_curve(run: Path, data: Path, out: Path, matcher: str | None = None, split: str = "test",
              occlusion: float = 0.0, solver: str = "opencv", ransac_seeds: int = 1, say=print) -> list[dict]:
    """Evaluate every snapshot of ``run`` on ``data``; write ``OUT/curve.csv`` and ``OUT/curve.png``;
    return the rows (see the module docstring)."""
    from .evaluate import evaluate
    from .predict import RunConfigMismatch, predict

    run, out = Path(run), Path(out)
    if not (run / "run.json").is_file() or not (run / "train_log.csv").is_file():
        raise ValueError(f"{run}: not a training run folder (run.json and train_log.csv)")
    info = json.loads((run / "run.json").read_text(encoding="utf-8"))
    matcher = matcher or info.get("task")
    models = snapshot_models(run)
    if not models:
        raise ValueError(f"{run}: no snapshots/model-step*.pt and no model.pt to evaluate "
                         "(train with --snapshot-every N to keep snapshots)")
    own = hours_through(run)
    run_logged = max(own)
    try:
        chain_steps, chain_hours, chain = chain_cost(info["config"].get("init"), load_zoo(), None,
                                                     info.get("init_sha256"))
    except ZooError as exc:   # the curve still stands on the run's own hours
        say(f"the --init chain is not traced ({exc}); cpu_hours left empty")
        chain_steps, chain_hours, chain = 0, None, ""
    rows = []
    for step, model in models:
        if step not in own:                      # past the log, or a step it skipped
            raise ValueError(f"{model}: step {step} has no row in {run / 'train_log.csv'} (last logged step "
                             f"{run_logged}), so its CPU hours are unknown")
        step_dir = out / f"step-{step:06d}" / f"occlusion-{occlusion:.2f}"
        try:
            run_dir = predict(data, matcher, step_dir, split=split, occlusion=occlusion, checkpoint=str(model),
                              show_progress=False)
        except RunConfigMismatch:   # e.g. the run was trained again into the same folder since
            raise ValueError(f"{step_dir} holds predictions of another model or setting than {model}; "
                             f"delete {out} (or pass another --out) to evaluate the snapshots afresh") from None
        ev = evaluate(run_dir, solver=solver, ransac_seeds=ransac_seeds, show_progress=False)
        mean = json.loads((ev / "summary.json").read_text(encoding="utf-8"))["mean"]
        hours = own[step]
        row = {"step": step, "chain_steps": chain_steps, "own_cpu_hours": round(hours, 3),
               "cpu_hours": round(hours + chain_hours, 3) if chain_hours is not None else "",
               **{k: round(100 * mean[k], 1) for k in METRICS}, "model": str(model)}
        say(f"step {step:,} ({row['own_cpu_hours']:.2f} own CPU h): IR {row['ir']:.1f} / FMR {row['fmr']:.1f} / "
            f"RR {row['rr']:.1f} / PIR {row['pir']:.1f}")
        rows.append(row)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "curve.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _plot(rows, out / "curve.png", f"{run} on {Path(data).name} ({split}, occlusion {occlusion:g})"
          + (f"; starts from {chain}" if chain else ""))
    return rows


def first_reaching(rows: list[dict], metric: str, target: float) -> dict | None:
    """The first row (by step) whose ``metric`` is >= ``target``; None if none is."""
    return next((r for r in rows if r[metric] >= target), None)


def _plot(rows: list[dict], png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chain = all(r["cpu_hours"] != "" for r in rows)
    x = [r["cpu_hours"] if chain else r["own_cpu_hours"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for key, label in (("ir", "IR"), ("rr", "RR"), ("fmr", "FMR")):
        ax.plot(x, [r[key] for r in rows], marker="o", label=label)
    for xi, r in zip(x, rows):
        ax.annotate(f"{r['step']:,}", (xi, r["rr"]), textcoords="offset points", xytext=(0, 6), fontsize=7,
                    ha="center")
    ax.set_xlabel("CPU hours (whole --init chain)" if chain else "CPU hours (this run)")
    ax.set_ylabel("%")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
