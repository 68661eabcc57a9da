"""Where an experiment stands (``i2pbench experiment status FILE``): per arm and seed, the steps its
training has logged against its budget, the CPU hours spent, the recent time per step and what the
remaining steps cost at that rate, the resume state saved in ``checkpoints/in-progress/``, the zoo
model it shipped and the evaluations it has. Reads files only; starts and changes nothing.

A run's numbers come from its ``train_log.csv`` (``step``, ``time_s``: the seconds each step took,
so the hours are compute time, not wall time between sessions) and ``model.pt`` (a finished
training is one whose export reached ``max_steps``, as ``experiment run`` decides).
"""

from __future__ import annotations

import csv
import statistics
from dataclasses import dataclass
from pathlib import Path

from .experiment import Experiment, eval_cards, trained_steps

IN_PROGRESS = Path("checkpoints") / "in-progress"
RESULTS = Path("results")   # the committed evaluations of zoo models: results/<card>/<name>/
RECENT_STEPS = 200   # the time per step is the median of this many last logged steps


@dataclass
class RunStatus:
    """One arm and seed. ``state``: not started / training (steps logged, budget not reached) /
    finished (its model.pt reached the budget) / shipped (the zoo lists its ship name). Hours in CPU
    hours of step time; ``s_per_step`` the median of the last :data:`RECENT_STEPS` steps (None
    before any); ``remaining_h`` the steps left at that rate (None when it cannot be estimated)."""

    arm: str
    seed: int
    run: Path
    state: str
    logged_steps: int
    max_steps: int
    cpu_hours: float
    s_per_step: float | None
    remaining_h: float | None
    saved_step: int          # step of the resume state in checkpoints/in-progress (0: none)
    zoo_name: str            # the arm's ship name for this seed ("" when it ships none)
    shipped: bool
    evaluated: list[str]     # cards with a summary at occlusion 0: the experiment's evaluation
                             # folders, then the zoo model's committed results/<card>/<name>/


def _log(run: Path) -> list[tuple[int, float]]:
    """(step, seconds) of each logged step; [] without a log. Rows that do not parse are skipped:
    this is a progress view, the trainer itself refuses a broken log on resume."""
    path = run / "train_log.csv"
    if not path.is_file():
        return []
    out = []
    with path.open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            try:
                out.append((int(row["step"]), float(row["time_s"])))
            except (KeyError, TypeError, ValueError):
                continue
    return out


def _saved_step(exp: Experiment, run: Path, store: Path) -> int:
    rows = _log(store / exp.name / run.name)
    return rows[-1][0] if rows else 0


def _has_summary(row: Path) -> bool:
    return any((row / "occlusion-0.00").glob("eval-*/summary.json"))


def run_status(exp: Experiment, zoo: dict, store: Path = IN_PROGRESS, results: Path = RESULTS) -> list[RunStatus]:
    """The status of every arm and seed of ``exp`` (paths relative to the working directory, as
    ``experiment run`` writes them)."""
    cards = eval_cards(exp)
    ship_names = {(a.name, seed): name for a in exp.arms for seed, name in a.shipped_models()}
    out = []
    for arm in exp.arms:
        for seed in arm.seeds:
            run = arm.run_dir(exp.root, seed)
            log = _log(run)
            logged = log[-1][0] if log else 0
            hours = sum(t for _, t in log) / 3600.0
            recent = [t for _, t in log[-RECENT_STEPS:]]
            per_step = statistics.median(recent) if recent else None
            finished = trained_steps(run) >= arm.max_steps
            name = ship_names.get((arm.name, seed), "")
            shipped = bool(name) and name in zoo     # shipped on another machine counts: the zoo holds it
            left = max(arm.max_steps - logged, 0)
            remaining = (0.0 if finished or shipped
                         else left * per_step / 3600.0 if per_step is not None else None)
            state = ("shipped" if shipped else "finished" if finished
                     else "training" if logged else "not started")
            evaluated = [Path(data).name for data, evals, _ in cards if _has_summary(evals / f"{arm.name}-s{seed}")]
            if shipped and results.is_dir():
                evaluated += [c.name for c in sorted(results.iterdir())
                              if c.name not in evaluated and _has_summary(c / name)]
            out.append(RunStatus(arm.name, seed, run, state, logged, arm.max_steps, hours, per_step, remaining,
                                 _saved_step(exp, run, store), name, shipped, evaluated))
    return out
