"""Speed benchmarks (``i2pbench bench ...``): print figures, medians of fresh repeats."""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from pathlib import Path


def bench_prepare(raw: Path, protocol: str, repeats: int, workers: int, fusion: str | None, console) -> dict:
    """End-to-end prepare of ``raw`` into fresh temporary folders; prints and returns the medians."""
    import tomllib

    from .prepare import prepare
    from .protocol import Protocol, load_protocol

    card = load_protocol(protocol)
    if fusion:
        data = tomllib.loads(card.source_text)
        data["pairs"]["fusion"] = fusion
        card = Protocol(card.name, card.version, data, card.source_text)
    runs = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            res = prepare(raw, Path(tmp) / "out", card, workers=workers, show_progress=False)
        t = res.summary["timings"]
        runs.append(t)
        console.print(f"run {i + 1}: {t['total_s']:.2f} s, {t['frames_per_s']:.1f} frames/s "
                      f"(checks {t['check_frames_s']:.1f} s, fusion {t['fuse_s']:.1f} s, overlaps {t['overlap_s']:.1f} s)")
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    frames = res.summary["frames"]["found"]
    console.print(f"[bold]prepare {protocol} ({card.pairs.fusion}), {frames} frames, "
                  f"{workers} workers: median {med['total_s']:.2f} s = {frames / med['total_s']:.1f} frames/s[/] "
                  f"({res.summary['pairs']['total']} pairs, {res.summary['fragments']['written']} fragments)")
    return med


def bench_synthetic(frames: int, repeats: int, workers: int, console, protocol: str = "synthetic") -> dict:
    """Render ``frames`` synthetic frames (one sequence of the card's look: ``synthetic-train``
    adds the fine surface detail) into fresh folders; frames/s median."""
    from .datasets.synthetic import SyntheticConfig, render_dataset
    from .protocol import load_protocol

    cfg = dataclasses.replace(SyntheticConfig.from_protocol(load_protocol(protocol)), scenes=1,
                              sequences_per_scene=1, frames_per_sequence=frames, test_scenes=0)
    rates = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            render_dataset(Path(tmp) / "raw", dataclasses.replace(cfg, seed=i), workers=workers)
            wall = time.perf_counter() - t0
        rates.append(frames / wall)
        console.print(f"run {i + 1}: {frames} frames in {wall:.2f} s = {frames / wall:.1f} frames/s")
    med = statistics.median(rates)
    console.print(f"[bold]synthetic rendering ({protocol}), 640x480, {workers} workers: median {med:.1f} frames/s[/]")
    return {"frames_per_s": med}


def bench_harness(data: Path, outlier_ratio: float, repeats: int, threads: int, console) -> dict:
    """Per pair: load (image, depth, cloud), pixel-point ground truth, OpenCV PnP-RANSAC and metrics,
    for oracle correspondences with ``outlier_ratio`` outliers. Medians over pairs and repeats."""
    import cv2
    import numpy as np

    from .evaluate import eval_settings, evaluate_pair
    from .groundtruth import pixel_point_mutual
    from .loader import PreparedPairs
    from .matcher import create_matcher

    cv2.setNumThreads(threads)
    pairs = PreparedPairs(data, "test")
    s = eval_settings(pairs.protocol, "opencv", 1)
    oracle = create_matcher("oracle", outlier_ratio=outlier_ratio).setup("cpu")   # via the registry
    corrs = [oracle.match(*pairs.load(k)) for k in range(len(pairs))]  # the matcher, outside the timing
    parts = {"load": [], "ground_truth": [], "pnp_and_metrics": [], "total": []}
    for _ in range(repeats):
        for k, corr in enumerate(corrs):
            t0 = time.perf_counter()
            pair, target = pairs.load(k)
            t1 = time.perf_counter()
            pixel_point_mutual(target.depth, pair.points, pair.intrinsics, target.cam_from_cloud)
            t2 = time.perf_counter()
            evaluate_pair(corr, pair, target, s)
            t3 = time.perf_counter()
            for key, v in (("load", t1 - t0), ("ground_truth", t2 - t1), ("pnp_and_metrics", t3 - t2),
                           ("total", t3 - t0)):
                parts[key].append(v)
    med = {k: 1000 * statistics.median(v) for k, v in parts.items()}
    console.print(f"[bold]harness per pair ({len(pairs)} pairs x {repeats}, oracle {outlier_ratio:.0%} outliers, "
                  f"{threads} threads): median total {med['total']:.1f} ms[/] (load {med['load']:.1f} ms, ground truth "
                  f"{med['ground_truth']:.1f} ms, PnP + metrics {med['pnp_and_metrics']:.1f} ms; "
                  f"{np.median([len(c) for c in corrs]):.0f} correspondences)")
    return med


def bench_evaluation(run: Path, repeats: int, threads: int, console) -> dict:
    """``evaluate``'s own per-pair step (:func:`i2pbench.evaluate.score_pair`: load what scoring
    reads, IR / FMR, PIR with the patch ground truth, PnP-RANSAC) on a run's cached predictions,
    e.g. the shipped teacher's. The first pass starts from an empty patch cache (a run's first
    evaluation); the later ``repeats`` passes read it (every re-evaluation: another solver,
    RANSAC orders, a report). Medians per pair; nothing in the run folder is written."""
    import json

    import cv2
    import numpy as np

    from .evaluate import eval_settings, score_pair
    from .loader import PreparedPairs

    cv2.setNumThreads(threads)
    run = Path(run)
    cfg = json.loads((run / "run.json").read_text())["config"]
    pairs = PreparedPairs(cfg["data"], cfg["split"], cfg["occlusion"])
    s = eval_settings(pairs.protocol, "opencv", 1)
    cold, warm = [], []
    with tempfile.TemporaryDirectory() as cache:
        for rep in range(1 + repeats):
            for k in range(len(pairs)):
                row = score_pair(run, pairs, k, s, Path(cache))
                if row["status"] != "ok":
                    raise ValueError(f"{run}: pair {row['pair_id']} is {row['status']}; bench a complete run")
                (cold if rep == 0 else warm).append(row["harness_time_s"])
                has_pir = not np.isnan(row["pir"])
    med_cold, med_warm = 1000 * statistics.median(cold), 1000 * statistics.median(warm)
    console.print(f"[bold]evaluation per pair ({cfg['matcher']['name']} predictions, {len(pairs)} pairs, "
                  f"{'with' if has_pir else 'without'} PIR, {threads} threads): median {med_warm:.1f} ms[/] with the "
                  f"patch cache filled ({repeats} passes), {med_cold:.1f} ms with an empty cache (the first evaluation on a benchmark)")
    return {"warm_ms": med_warm, "cold_ms": med_cold, "pairs": len(pairs)}
