"""``i2pbench bench matchers``: the matcher time of several models on the same pairs, interleaved.

Table 9 of a results page takes each row's time from that row's own evaluation, which may have
run at another time beside other work on the cores; only the order of two such figures is firm.
This benchmark times every model in one process on the same pairs, model after model within each
pair (so a change in the machine's load reaches every model alike), after one untimed warm-up
match per model, and prints the median and spread of ``match`` per pair with each model's weight
count and correspondence count. Figures compare within one run only.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from dataclasses import dataclass
from pathlib import Path


class BenchMatchersError(ValueError):
    """A model or option that cannot be benchmarked (the message names it)."""


@dataclass(frozen=True)
class ModelSpec:
    """One benched model: its label, matcher name and checkpoint file."""

    label: str
    matcher: str
    checkpoint: Path


def parse_model(text: str, zoo: dict) -> ModelSpec:
    """``NAME`` (a zoo model) or ``MATCHER:CHECKPOINT`` (a file, e.g. a run's model.pt)."""
    from .zoo import ZooError, resolve_checkpoint

    if text in zoo:
        e = zoo[text]
        try:
            return ModelSpec(text, e.matcher, e.verified_path())
        except ZooError as exc:
            raise BenchMatchersError(str(exc)) from None
    if ":" in text:
        matcher, ckpt = text.split(":", 1)
        path = Path(ckpt)
        if not path.is_file():
            raise BenchMatchersError(f"--model {text}: {ckpt} is not a file")
        try:
            return ModelSpec(text, matcher, resolve_checkpoint(path, zoo))
        except ZooError as exc:
            raise BenchMatchersError(str(exc)) from None
    names = ", ".join(zoo) or "none"
    raise BenchMatchersError(f"--model {text}: neither a zoo model ({names}) nor MATCHER:CHECKPOINT")


def weights_millions(checkpoint: Path) -> float:
    """Floating-point values in the checkpoint's ``model`` state dict, in millions (weights-only load)."""
    import torch

    from .files import load_torch_file

    state = load_torch_file(checkpoint, what="checkpoint").get("model", {})
    return sum(v.numel() for v in state.values() if torch.is_tensor(v) and v.is_floating_point()) / 1e6


def bench_matchers(data: Path, models: list[str], pairs: int, threads: int, console, split: str = "test",
                   out: Path | None = None) -> list[dict]:
    """Time ``match`` of every model of ``models`` on ``pairs`` pairs spread evenly over ``split``,
    round-robin; returns one dict per model (median / quartiles
    in ms, weights, median correspondences) and writes them to ``out`` (JSON) when given."""
    import numpy as np
    import torch
    from rich.table import Table

    from .files import atomic_write_text
    from .loader import PreparedPairs
    from .matcher import create_matcher
    from .zoo import load_zoo

    if pairs < 1:
        raise BenchMatchersError("--pairs must be >= 1")
    if not models:
        raise BenchMatchersError("give at least one --model")
    torch.set_num_threads(threads)
    zoo = load_zoo()
    specs = [parse_model(m, zoo) for m in models]
    matchers = []
    for s in specs:
        try:
            m = create_matcher(s.matcher, checkpoint=str(s.checkpoint)).setup("cpu")
        except (KeyError, TypeError, ValueError) as exc:
            raise BenchMatchersError(f"--model {s.label}: {exc}") from None
        if m.uses_ground_truth:
            raise BenchMatchersError(f"--model {s.label}: matcher {s.matcher} reads the ground truth; bench learned matchers")
        matchers.append(m)
    try:
        ds = PreparedPairs(data, split, depth_to_matcher=True)
        card_depth = ds.protocol.input.depth_to_matcher   # what a matcher without uses_query_depth gets
    except (OSError, ValueError) as exc:
        raise BenchMatchersError(f"--data {data}: {exc}") from None
    if len(ds) == 0:
        raise BenchMatchersError(f"{data}: no {split} pairs")

    def given(pair, m):
        """The pair as ``predict`` hands it to ``m``: the query depth only where it is granted."""
        return pair if m.uses_query_depth or card_depth else dataclasses.replace(pair, depth=None)

    idx = np.unique(np.linspace(0, len(ds) - 1, min(pairs, len(ds))).round().astype(int))
    times: list[list[float]] = [[] for _ in specs]
    counts: list[list[int]] = [[] for _ in specs]
    first, _ = ds.load(int(idx[0]))
    for m in matchers:                                   # warm-up: first-call allocations, lazy imports
        m.match(given(first, m))
    for k in idx:
        pair, _ = ds.load(int(k))
        for i, m in enumerate(matchers):
            p = given(pair, m)
            t0 = time.perf_counter()
            corr = m.match(p)
            times[i].append(time.perf_counter() - t0)
            counts[i].append(len(corr.scores))
    rows = []
    for s, t, c in zip(specs, times, counts):
        q1, med, q3 = (1000 * v for v in np.percentile(t, [25, 50, 75]))
        rows.append({"model": s.label, "matcher": s.matcher, "checkpoint": str(s.checkpoint),
                     "weights_m": round(weights_millions(s.checkpoint), 3), "median_ms": round(med, 1),
                     "q1_ms": round(q1, 1), "q3_ms": round(q3, 1), "median_correspondences": statistics.median(c),
                     "pairs": len(t)})
    table = Table(title=f"matcher time per pair, {len(idx)} {split} pairs of {data}, {threads} thread(s), interleaved")
    for col in ("model", "matcher", "weights (M)", "median ms", "quartiles ms", "correspondences"):
        table.add_column(col, overflow="fold")
    for r in rows:
        table.add_row(r["model"], r["matcher"], f"{r['weights_m']:.2f}", f"{r['median_ms']:.0f}",
                      f"{r['q1_ms']:.0f}-{r['q3_ms']:.0f}", f"{r['median_correspondences']:.0f}")
    console.print(table)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(out), json.dumps({"data": str(data), "split": split, "threads": threads, "pairs": int(len(idx)),
                                         "rows": rows}, indent=2) + "\n")
    return rows

