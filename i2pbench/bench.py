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
    console.print(f"[bold]prepare {protocol} ({fusion or card.pairs.get('fusion')}), {frames} frames, "
                  f"{workers} workers: median {med['total_s']:.2f} s = {frames / med['total_s']:.1f} frames/s[/] "
                  f"({res.summary['pairs']['total']} pairs, {res.summary['fragments']['written']} fragments)")
    return med


def bench_synthetic(frames: int, repeats: int, workers: int, console) -> dict:
    """Render ``frames`` synthetic frames (one sequence) into fresh folders; frames/s median."""
    from .datasets.synthetic import SyntheticConfig, render_dataset

    cfg = SyntheticConfig(scenes=1, sequences_per_scene=1, frames_per_sequence=frames)
    rates = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            stats = render_dataset(Path(tmp) / "raw", dataclasses.replace(cfg, seed=i), workers=workers)
            wall = time.perf_counter() - t0
        rates.append(frames / wall)
        console.print(f"run {i + 1}: {frames} frames in {wall:.2f} s = {frames / wall:.1f} frames/s")
    med = statistics.median(rates)
    console.print(f"[bold]synthetic rendering, 640x480, {workers} workers: median {med:.1f} frames/s[/]")
    return {"frames_per_s": med}
