"""``i2pbench bench train``: the cost of one training step of several trainers, interleaved.

A training log's ``time_s`` is the wall time of a step on whatever else the cores were doing at
that moment: two runs started with ``--parallel 2`` slow each other, and a log read alone cannot
say whether a model is slow or its neighbour was busy. This benchmark builds every trainer's task
on one prepared folder (random weights, the given preset and params) and times the phases of a
step the way :class:`i2pbench.training.Trainer` runs them: building the sample (load,
augmentation, subsampling, ground truth), the forward, the loss and the backward plus the Adam
update, one sample per step (``--precision bf16``: the forward under bfloat16 autocast, as
``i2pbench train --precision bf16``). Trainers take turns within each step (so a change in the machine's
load reaches all of them alike), after one untimed warm-up step each. Figures compare within one
run only; ``hours_per_1k_steps`` is the median step times 1,000, for planning a budget.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

PHASES = ("sample", "forward", "loss", "backward")


class BenchTrainError(ValueError):
    """A trainer or option that cannot be benchmarked (the message names it)."""


def _task(name: str, data: Path, preset: str, params: dict):
    """Trainer ``name``'s task on ``data`` (refuses an unknown trainer, param or folder, naming it)."""
    from .training import trainer_task

    try:
        task_cls = trainer_task(name)
    except LookupError as exc:
        raise BenchTrainError(f"--trainer {name}: {exc}") from None
    try:
        return task_cls(data, preset, dict(params))
    except (ValueError, FileNotFoundError, OSError) as exc:
        raise BenchTrainError(f"--trainer {name}: {exc}") from None


def _build(task):
    """(task, model, optimiser, seconds spent preparing): the task's state prepared as a fresh run does."""
    import torch

    t0 = time.perf_counter()
    task.load_state(task.prepare_state())   # e.g. neighbour-limit calibration
    prepare_s = time.perf_counter() - t0
    model = task.build_model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    return task, model, opt, prepare_s


def _step(task, model, opt, index: int, seed: int, precision: str = "fp32") -> dict[str, float]:
    """One timed training step (seconds per phase), in the order the Trainer runs it."""
    import torch

    from .training import autocast, to_float32

    t0 = time.perf_counter()
    batch = task.sample(index, seed)
    t1 = time.perf_counter()
    model.train()
    opt.zero_grad(set_to_none=True)
    with autocast(precision, "cpu"):
        feats = model(*task.forward_inputs(batch, "cpu"))
    feats = to_float32(feats)
    t2 = time.perf_counter()
    terms = task.loss(feats, batch, torch.Generator().manual_seed(seed))
    t3 = time.perf_counter()
    terms["loss"].backward()
    opt.step()
    t4 = time.perf_counter()
    return {"sample": t1 - t0, "forward": t2 - t1, "loss": t3 - t2, "backward": t4 - t3}


def time_trainers(data: Path, trainers: list[str], steps: int, preset: str = "cpu", params: dict | None = None,
                  precision: str = "fp32") -> list[dict]:
    """The figures of :func:`bench_train` without printing: one dict per trainer with the median
    seconds of each phase (``sample_s`` ... ``backward_s``, the backward including the update),
    ``step_s`` (the whole step) with its quartiles, ``compute_s`` (the step without building the
    sample, which a DataLoader worker does in training), parameters in millions."""
    import numpy as np
    import torch

    from .training import prepare_for_precision

    if steps < 1:
        raise BenchTrainError("--steps must be >= 1")
    if not trainers:
        raise BenchTrainError("give at least one --trainer")
    if len(set(trainers)) != len(trainers):
        raise BenchTrainError("--trainer: each trainer once")
    if precision not in ("fp32", "bf16"):
        raise BenchTrainError(f"--precision must be fp32 or bf16, not {precision!r}")
    torch.manual_seed(0)
    tasks = [_task(name, Path(data), preset, params or {}) for name in trainers]   # every refusal before any work
    built = [_build(task) for task in tasks]
    for _, model, _, _ in built:
        prepare_for_precision(model, precision)   # as the trainer does
    size = built[0][0].train_size()
    times: list[list[dict]] = [[] for _ in trainers]
    for task, model, opt, _ in built:   # warm-up: first-call allocations, lazy imports
        _step(task, model, opt, 0, 0, precision)
    for k in range(steps):
        index = (k + 1) % size
        for i, (task, model, opt, _) in enumerate(built):
            times[i].append(_step(task, model, opt, index, k + 1, precision))
    rows = []
    for name, (task, model, _, prepare_s), t in zip(trainers, built, times):
        totals = [sum(s.values()) for s in t]
        q1, med, q3 = np.percentile(totals, [25, 50, 75])
        row = {"trainer": name, "parameters_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 3),
               "prepare_s": round(prepare_s, 2), "steps": len(t), "precision": precision}
        row |= {f"{p}_s": round(statistics.median(s[p] for s in t), 3) for p in PHASES}
        row |= {"step_s": round(float(med), 3), "q1_s": round(float(q1), 3), "q3_s": round(float(q3), 3),
                "compute_s": round(statistics.median(sum(s.values()) - s["sample"] for s in t), 3),
                "hours_per_1k_steps": round(float(med) * 1000 / 3600, 2)}
        rows.append(row)
    return rows


def bench_train(data: Path, trainers: list[str], steps: int, threads: int, console, preset: str = "cpu",
                params: dict | None = None, out: Path | None = None, precision: str = "fp32") -> list[dict]:
    """Time ``steps`` training steps of every trainer of ``trainers`` on ``data``'s train pairs,
    trainer after trainer within each step (:func:`time_trainers`), print them and write them to
    ``out`` (JSON) when given."""
    import torch
    from rich.table import Table

    from .files import atomic_write_text

    torch.set_num_threads(threads)
    rows = time_trainers(data, trainers, steps, preset, params, precision)
    table = Table(title=f"training step, {steps} step(s) of {data}'s train pairs, preset {preset}, {precision}, "
                        f"{threads} thread(s), interleaved")
    table.add_column("trainer", no_wrap=True)
    for col in ("params (M)", *(f"{p} s" for p in PHASES), "step s", "quartiles s", "h / 1k steps"):
        table.add_column(col, overflow="fold")
    for r in rows:
        table.add_row(r["trainer"], f"{r['parameters_m']:.2f}", *(f"{r[f'{p}_s']:.3f}" for p in PHASES),
                      f"{r['step_s']:.3f}", f"{r['q1_s']:.2f}-{r['q3_s']:.2f}", f"{r['hours_per_1k_steps']:.2f}")
    console.print(table)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(out), json.dumps({"data": str(data), "preset": preset, "precision": precision,
                                                 "params": params or {}, "threads": threads, "steps": steps,
                                                 "rows": rows}, indent=2) + "\n")
    return rows
