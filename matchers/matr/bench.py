"""Teacher speed benchmarks (they print figures; nothing is asserted).

    python -m i2pbench_matchers.matr.bench forward --preset paper --points 25000 --threads 2
    python -m i2pbench_matchers.matr.bench train-step --preset cpu --data data/synthetic --threads 2

``forward``: one 480x640 pair (a 7scenes-mini test pair when ``--data`` is given, else the shared
fixture's input) with ``--points`` points, random weights: the model forward (both backbones,
fusion, patch pyramid; ``encode_s`` with the full-resolution fine map as in training) and
``forward_and_matching_s``, the inference path (fine map at the stride-2 pixels patches sample,
coarse + fine matching), plus the two backbones alone; timed separately from the data pipeline
(pyramid, patches); median of ``--repeats`` after one warm-up, ``torch.set_num_threads`` fixed.
``train-step``: median time of a full training step (forward, losses, backward, Adam) of a preset
on prepared train samples, excluding sample building (done by DataLoader workers in training);
``--task teamatch`` the same with the teachability regulariser.
``match``: per-pair time of the ``teacher`` and ``teamatch`` plug-ins on one checkpoint.
``overfit``: fit one fixed sample and print the loss, fine recall and feature collapse (diagnostic).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from i2pbench.loader import PreparedPairs, random_subset

from .inputs import build_input
from .model import MATR, preset
from .teacher import match_input


def _pair(data: str | None, points: int):
    if data:
        pp = PreparedPairs(data, "test", depth_to_matcher=True)
        k = int(np.argmax([r["num_points"] for r in pp.rows]))
        pair, _ = pp.load(k)
        rgb, depth, pts, intr = pair.image, pair.depth, pair.points, pair.intrinsics
    else:
        from i2pbench.types import Intrinsics

        z = np.load(Path(__file__).resolve().parents[2] / ".." / "shared" / "fixtures" / "matr-reference" / "input.npz")
        g = np.clip(np.round((z["image"] + z["image_mean"]) * 255), 0, 255).astype(np.uint8)
        rgb, depth, pts = np.repeat(g[..., None], 3, 2), z["depth"], z["points"]
        intr = Intrinsics.from_matrix(z["intrinsics"].astype(np.float64))
    rng = np.random.default_rng(0)
    pts = random_subset(pts, points, rng)
    if len(pts) < points:  # top up with jittered copies so the count is the one asked for
        extra = pts[rng.integers(0, len(pts), points - len(pts))] + rng.normal(0, 0.005, (points - len(pts), 3))
        pts = np.concatenate([pts, extra.astype(np.float32)])
    return rgb, depth, pts.astype(np.float32), intr


def bench_forward(preset_name: str, points: int, repeats: int, threads: int, data: str | None) -> dict:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = MATR(preset(preset_name)).eval()
    cfg = model.cfg
    rgb, depth, pts, intr = _pair(data, points)
    t0 = time.perf_counter()
    inp = build_input(rgb, pts, intr, cfg.input_config(), list(cfg.default_neighbor_limits), depth=depth)
    t_data = time.perf_counter() - t0
    b = inp.to_torch()
    enc, full, img_t, pcd_t = [], [], [], []
    with torch.no_grad():
        for i in range(repeats + 1):
            t0 = time.perf_counter()
            model.img_backbone(b["image"][None, None], 2)
            t1 = time.perf_counter()
            model.pcd_backbone(b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"])
            t2 = time.perf_counter()
            if i:
                img_t.append(t1 - t0)
                pcd_t.append(t2 - t1)
            t0 = time.perf_counter()
            model.encode(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"])
            t1 = time.perf_counter()
            out = match_input(model, inp)
            t2 = time.perf_counter()
            if i:
                enc.append(t1 - t0)
                full.append(t2 - t1)
    res = {"preset": preset_name, "points": len(pts), "image": f"{rgb.shape[0]}x{rgb.shape[1]}", "threads": threads,
           "encode_s": statistics.median(enc), "forward_and_matching_s": statistics.median(full),
           "image_backbone_s": statistics.median(img_t), "point_backbone_s": statistics.median(pcd_t),
           "data_pipeline_s": t_data, "correspondences": len(out["point_indices"]), "repeats": repeats}
    return res


def bench_train_step(preset_name: str, data: str, repeats: int, threads: int, task_name: str = "teacher") -> dict:
    from i2pbench.training import trainer_task

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    task = trainer_task(task_name)(data, preset_name)
    task.load_state(task.prepare_state())
    model = task.build_model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    samples = [task.sample(i % task.train_size(), i) for i in range(repeats + 1)]
    times = []
    for i, b in enumerate(samples):
        t0 = time.perf_counter()
        terms = task.loss(model(*task.forward_inputs(b, "cpu")), b, torch.Generator().manual_seed(i))
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        if i:
            times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    task.sample(0, 0)
    return {"task": task_name, "preset": preset_name, "threads": threads, "train_step_s": statistics.median(times),
            "sample_build_s": time.perf_counter() - t0, "points": int(len(samples[0]["points"][0])),
            "image": "x".join(map(str, samples[0]["image"].shape)), "repeats": repeats}


def bench_match(checkpoint: str, data: str, pairs: int, repeats: int, threads: int) -> dict:
    """Per-pair ``match()`` time of the ``teacher`` and ``teamatch`` plug-ins on the same checkpoint
    and pairs, interleaved (median over pairs x repeats), to show inference cost is the same."""
    from i2pbench.matcher import create_matcher

    torch.set_num_threads(threads)
    pp = PreparedPairs(data, "test", depth_to_matcher=True)
    loaded = [pp.load(i)[0] for i in range(min(pairs, len(pp)))]
    matchers = {n: create_matcher(n, checkpoint=checkpoint).setup("cpu") for n in ("teacher", "teamatch")}
    times = {n: [] for n in matchers}
    for pair in loaded[:1]:
        for m in matchers.values():
            m.match(pair)  # warm-up
    names = list(matchers)
    for rep in range(repeats):
        for pair in loaded:
            for n in (names if rep % 2 == 0 else names[::-1]):   # alternate who goes first
                m = matchers[n]
                t0 = time.perf_counter()
                m.match(pair)
                times[n].append(time.perf_counter() - t0)
    med = {n: statistics.median(v) for n, v in times.items()}
    return {"pairs": len(loaded), "teacher_s": med["teacher"], "teamatch_s": med["teamatch"],
            "ratio": med["teamatch"] / med["teacher"]}


def overfit(data: str, lr: float, steps: int, threads: int, max_points: int = 3000, every: int = 10) -> list[dict]:
    """Fit one fixed training sample (no augmentation redraw) with the full teacher loss and print,
    every ``every`` steps, the loss terms, the fine recall and the norm of the mean L2-normalised
    fine feature of each modality (1.0 = every pixel / point has the same feature: collapse)."""
    from .train_teacher import TeacherTask

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    task = TeacherTask(data, "cpu", {"max_points_train": max_points})
    task.load_state(task.prepare_state())
    batch = task.sample(0, 1)
    model = task.build_model()
    opt = torch.optim.Adam(model.parameters(), lr)
    rows = []
    for it in range(steps):
        feats = model(*task.forward_inputs(batch, "cpu"))
        terms = task.loss(feats, batch, torch.Generator().manual_seed(it))
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        if it % every == 0 or it == steps - 1:
            row = {"step": it, "coarse": float(terms["coarse"]), "fine": float(terms["fine"]),
                   "fine_recall": float(terms["fine_recall"]),
                   "img_mean_norm": float(feats["img_feats_f"].detach().mean(0).norm()),
                   "pcd_mean_norm": float(feats["pcd_feats_f"].detach().mean(0).norm())}
            rows.append(row)
            print("  ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("forward")
    f.add_argument("--preset", default="paper")
    f.add_argument("--points", type=int, default=25000)
    f.add_argument("--repeats", type=int, default=5)
    f.add_argument("--threads", type=int, default=2)
    f.add_argument("--data", default=None, help="prepared folder (default: the shared fixture input)")
    t = sub.add_parser("train-step")
    t.add_argument("--preset", default="cpu")
    t.add_argument("--data", required=True)
    t.add_argument("--repeats", type=int, default=5)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--task", default="teacher", help="teacher or teamatch (any registered trainer)")
    o = sub.add_parser("overfit", help="the collapse diagnostic of reports/teacher_cpu.md")
    o.add_argument("--data", required=True)
    o.add_argument("--lr", type=float, default=1e-4)
    o.add_argument("--steps", type=int, default=80)
    o.add_argument("--threads", type=int, default=2)
    m = sub.add_parser("match")
    m.add_argument("--checkpoint", required=True)
    m.add_argument("--data", required=True)
    m.add_argument("--pairs", type=int, default=6)
    m.add_argument("--repeats", type=int, default=3)
    m.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    if a.cmd == "overfit":
        overfit(a.data, a.lr, a.steps, a.threads)
        return
    if a.cmd == "match":
        for name, value in bench_match(a.checkpoint, a.data, a.pairs, a.repeats, a.threads).items():
            print(f"{name:>24}: {value:.4f}" if isinstance(value, float) else f"{name:>24}: {value}")
        return
    res = bench_forward(a.preset, a.points, a.repeats, a.threads, a.data) if a.cmd == "forward" else \
        bench_train_step(a.preset, a.data, a.repeats, a.threads, a.task)
    for k, v in res.items():
        print(f"{k:>24}: {v:.3f}" if isinstance(v, float) else f"{k:>24}: {v}")


if __name__ == "__main__":
    main()
