"""``i2pbench bench shards``: a benchmark's predictions made once by one process and once by N
shard processes running at the same time, each run then scored by ``i2pbench evaluate``.

Prints, per configuration: wall time of the predictions, pairs per second, the peak resident
memory of a predicting process while matching (the largest ``peak_rss_mb`` of its pairs), the
evaluation's wall time, and the speed-up of the sharded
predictions; then checks that the two runs' per-pair results are equal (every column of
``results.csv`` but the timing / memory columns). Every step is the command a user runs
(``i2pbench predict [--shard i/N]``, ``i2pbench evaluate --run``), started as a subprocess with
``OMP_NUM_THREADS`` set, so the figures are what those commands cost. The runs are kept under
``--out`` (``single/`` and ``sharded/``) with ``bench-shards.json``.

The two evaluations share the benchmark's patch cache (``DATA/cache/patch-gt/``): the first one
on a benchmark computes it, the second reads it; both times are reported with the cache state.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

TIMING_COLUMNS = ("matcher_time_s", "peak_mem_mb", "peak_rss_mb", "harness_time_s")


class BenchError(ValueError):
    """A bench that cannot give honest figures (an existing output folder, a failed command)."""


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "i2pbench.cli", *args]


def run_at_once(commands: list[list[str]], env: dict, log_dir: Path) -> dict:
    """Start every command at once and wait for all of them.

    Returns:
        wall_s: seconds from the first start to the last exit; peak_rss_mb: the largest peak
        resident set of the processes (MiB, from ``wait4``'s rusage).
    Raises:
        BenchError: naming the command and its log when one exits non-zero.
    """
    log_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    procs = []
    for k, cmd in enumerate(commands):
        log = open(log_dir / f"process-{k}.log", "w")
        procs.append((subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT), cmd, log))
    peak_kb, failed = 0, []
    for proc, cmd, log in procs:
        _, status, usage = os.wait4(proc.pid, 0)   # the child's own rusage (Popen.wait gives none)
        proc.returncode = os.waitstatus_to_exitcode(status)
        log.close()
        peak_kb = max(peak_kb, usage.ru_maxrss)      # kilobytes on Linux
        if proc.returncode != 0:
            failed.append(f"`{' '.join(cmd[2:])}` exited {proc.returncode} (log: {log.name})")
    if failed:
        raise BenchError("; ".join(failed))
    return {"wall_s": time.perf_counter() - start, "peak_rss_mb": peak_kb / 1024.0}


def results_rows(run: Path) -> list[dict]:
    """Every row of the run's one evaluation's ``results.csv`` (values as text)."""
    evals = sorted(Path(run).glob("eval-*/results.csv"))
    if len(evals) != 1:
        raise BenchError(f"{run}: expected one evaluation, found {len(evals)}")
    with open(evals[0], newline="") as fh:
        return list(csv.DictReader(fh))


def without_timing(rows: list[dict]) -> list[dict]:
    """The rows minus the timing / memory columns: what two runs of one matcher must share."""
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]


def max_match_rss_mb(rows: list[dict]) -> float | None:
    """The largest ``peak_rss_mb`` of the pairs: the predicting processes' peak resident set while
    matching (``predict`` resets the peak before each pair, so ``wait4``'s figure for a predict
    process covers only its last pair)."""
    values = [float(r["peak_rss_mb"]) for r in rows if r.get("peak_rss_mb") not in (None, "")]
    values = [v for v in values if v == v]   # NaN where the OS gives no resettable peak
    return max(values) if values else None


def _cache_files(data: Path) -> int:
    folder = Path(data) / "cache" / "patch-gt"
    return sum(1 for _ in folder.glob("*.npz")) if folder.is_dir() else 0


def bench_shards(matcher: str, data: Path, out: Path, shards: int = 2, threads: int = 1,
                 checkpoint: str | None = None, params: list[str] | None = None, split: str = "test",
                 console=None) -> dict:
    """Run the bench (module docstring); returns the figures also written to ``out/bench-shards.json``."""
    data, out = Path(data), Path(out)
    if shards < 2:
        raise BenchError(f"--shards must be >= 2, got {shards}")
    if threads < 1:
        raise BenchError(f"--threads must be >= 1, got {threads}")
    if not (data / "pairs.jsonl").is_file():
        raise BenchError(f"{data}: not a prepared folder (no pairs.jsonl)")
    if out.exists():
        raise BenchError(f"{out} exists: the timings need fresh runs (remove it or name another --out)")
    say = console.print if console is not None else print
    predict = ["predict", "--matcher", matcher, "--data", str(data), "--split", split]
    if checkpoint:
        predict += ["--checkpoint", checkpoint]
    for p in params or []:
        predict += ["--param", p]
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    figures: dict = {"matcher": matcher, "checkpoint": checkpoint, "data": str(data), "split": split,
                     "shards": shards, "threads_per_process": threads, "cpu_count": os.cpu_count()}
    runs = {}
    for name, commands in (
            ("single", [_cli(*predict, "--out", str(out / "single"))]),
            ("sharded", [_cli(*predict, "--out", str(out / "sharded"), "--shard", f"{i}/{shards}")
                         for i in range(shards)])):
        say(f"bench shards: {name}, {len(commands)} process(es) x {threads} thread(s) ...")
        pred = run_at_once(commands, env, out / "logs" / f"{name}-predict")
        run = out / name / "occlusion-0.00"
        cached = _cache_files(data)
        ev = run_at_once([_cli("evaluate", "--run", str(run))], env, out / "logs" / f"{name}-evaluate")
        all_columns = results_rows(run)   # read once: the comparison and the memory figure
        rows = without_timing(all_columns)
        runs[name] = rows
        rss = max_match_rss_mb(all_columns)
        figures[name] = {"processes": len(commands), "pairs": len(rows), "predict_wall_s": pred["wall_s"],
                         "pairs_per_s": len(rows) / pred["wall_s"],
                         "peak_rss_mb": rss if rss is not None else pred["peak_rss_mb"],
                         "evaluate_wall_s": ev["wall_s"], "evaluate_peak_rss_mb": ev["peak_rss_mb"],
                         "patch_cache_files_before_evaluate": cached}
    figures["speedup"] = figures["single"]["predict_wall_s"] / figures["sharded"]["predict_wall_s"]
    figures["identical"] = runs["single"] == runs["sharded"]
    figures["ms_per_pair_single"] = 1000.0 * figures["single"]["predict_wall_s"] / max(1, figures["single"]["pairs"])
    (out / "bench-shards.json").write_text(json.dumps(figures, indent=2) + "\n")
    _print(figures, say, console)
    if not figures["identical"]:
        diff = next(i for i, (a, b) in enumerate(zip(runs["single"], runs["sharded"])) if a != b) \
            if len(runs["single"]) == len(runs["sharded"]) else "count"
        raise BenchError(f"the sharded run's per-pair results differ from the single process's (first at row {diff}); "
                         f"see {out}")
    return figures


def _print(f: dict, say, console) -> None:
    from rich.table import Table

    table = Table(title=f"{f['matcher']} on {f['data']} ({f['single']['pairs']} {f['split']} pairs, "
                        f"{f['threads_per_process']} thread(s) per process, {f['cpu_count']} CPUs)")
    for col in ("run", "processes", "predict wall", "pairs/s", "peak RSS / process", "evaluate wall"):
        table.add_column(col, justify="right")
    for name in ("single", "sharded"):
        r = f[name]
        table.add_row(name, str(r["processes"]), f"{r['predict_wall_s'] / 60:.1f} min", f"{r['pairs_per_s']:.3f}",
                      f"{r['peak_rss_mb']:.0f} MiB", f"{r['evaluate_wall_s'] / 60:.1f} min")
    if console is not None:
        console.print(table)
    say(f"speed-up of the sharded predictions: {f['speedup']:.2f}x; per-pair results identical: {f['identical']}")
