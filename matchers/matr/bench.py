"""Teacher speed benchmarks (they print figures; nothing is asserted).

    python -m i2pbench_matchers.matr.bench forward --preset paper --points 25000 --threads 2
    python -m i2pbench_matchers.matr.bench train-step --preset cpu --data data/synthetic --threads 2

``forward``: one 480x640 pair (the largest test pair of ``--data``, or the input of a reference
fixture folder given by ``--fixture``, one of the two required) with ``--points`` points, random weights: the model forward (both backbones,
fusion, patch pyramid; ``encode_s`` with the full-resolution fine map as in training) and
``forward_and_matching_s``, the inference path (fine map at the stride-2 pixels patches sample,
coarse + fine matching), plus the two backbones alone; timed separately from the data pipeline
(pyramid, patches); median of ``--repeats`` after one warm-up, ``torch.set_num_threads`` fixed.
``train-step``: median time of a full training step (forward, losses, backward, Adam) of a preset
on prepared train samples, excluding sample building (done by DataLoader workers in training);
``--task teamatch`` the same with the teachability regulariser; ``--precision bf16`` the step with
the forward under bfloat16 autocast (``i2pbench train --precision bf16``).
``--precision bf16``: the opt-in bfloat16 image backbone, with the share of the fp32 run's coarse
pairs and fine correspondences it keeps.
``conv``: GMAC/s of the paper image backbone's 3x3 convolutions (float32, channels-last, bf16)
against a float32 GEMM: the float32 convolution is already near the GEMM's rate, so a 2x faster
float32 forward needs fewer multiplications, not a better kernel.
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


def _pair(data: str | None, points: int, fixture: str | None = None):
    if not data and not fixture:
        raise SystemExit("give --data (a prepared folder) or --fixture (a folder holding input.npz)")
    if data:
        pp = PreparedPairs(data, "test", depth_to_matcher=True)
        k = int(np.argmax([r["num_points"] for r in pp.rows]))
        pair, _ = pp.load(k)
        rgb, depth, pts, intr = pair.image, pair.depth, pair.points, pair.intrinsics
    else:
        from i2pbench.types import Intrinsics

        z = np.load(Path(fixture) / "input.npz")
        g = np.clip(np.round((z["image"] + z["image_mean"]) * 255), 0, 255).astype(np.uint8)
        rgb, depth, pts = np.repeat(g[..., None], 3, 2), z["depth"], z["points"]
        intr = Intrinsics.from_matrix(z["intrinsics"].astype(np.float64))
    rng = np.random.default_rng(0)
    pts = random_subset(pts, points, rng)
    if len(pts) < points:  # top up with jittered copies so the count is the one asked for
        extra = pts[rng.integers(0, len(pts), points - len(pts))] + rng.normal(0, 0.005, (points - len(pts), 3))
        pts = np.concatenate([pts, extra.astype(np.float32)])
    return rgb, depth, pts.astype(np.float32), intr


REFERENCE_FORWARD_S = 5.8   # the reference 2D3D-MATR, paper preset, 480x640, 25k points, 2 threads (brief)


def bench_forward(preset_name: str, points: int, repeats: int, threads: int, data: str | None,
                  precision: str = "fp32", fixture: str | None = None) -> dict:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = MATR(preset(preset_name)).eval()
    cfg = model.cfg
    rgb, depth, pts, intr = _pair(data, points, fixture)
    t0 = time.perf_counter()
    inp = build_input(rgb, pts, intr, cfg.input_config(), list(cfg.default_neighbor_limits), depth=depth)
    t_data = time.perf_counter() - t0
    b = inp.to_torch()
    enc, full, img_t, pcd_t = [], [], [], []
    with torch.no_grad():
        for i in range(repeats + 1):
            t0 = time.perf_counter()
            model.image_maps(b["image"], 2, precision)
            t1 = time.perf_counter()
            model.pcd_backbone(b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"])
            t2 = time.perf_counter()
            if i:
                img_t.append(t1 - t0)
                pcd_t.append(t2 - t1)
            t0 = time.perf_counter()
            model.encode(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"],
                         image_precision=precision)
            t1 = time.perf_counter()
            out = match_input(model, inp, image_precision=precision)
            t2 = time.perf_counter()
            if i:
                enc.append(t1 - t0)
                full.append(t2 - t1)
    res = {"preset": preset_name, "precision": precision, "points": len(pts), "image": f"{rgb.shape[0]}x{rgb.shape[1]}",
           "threads": threads, "encode_s": statistics.median(enc), "forward_and_matching_s": statistics.median(full),
           "image_backbone_s": statistics.median(img_t), "point_backbone_s": statistics.median(pcd_t),
           "data_pipeline_s": t_data, "correspondences": len(out["point_indices"]), "repeats": repeats}
    if preset_name == "paper":
        res["vs_reference_5.8s"] = res["forward_and_matching_s"] / REFERENCE_FORWARD_S
    if precision != "fp32":   # how far the approximation moves the output (random weights)
        with torch.no_grad():
            ref = match_input(model, inp)
        same = lambda r: {(tuple(p), i) for p, i in zip(r["pixels_xy"], r["point_indices"])}  # noqa: E731
        res["fp32_coarse_pairs_kept"] = len({tuple(p) for p in ref["patch_pairs"]} & {tuple(p) for p in out["patch_pairs"]}) \
            / max(len(ref["patch_pairs"]), 1)
        res["fp32_fine_corr_kept"] = (len(same(ref) & same(out)) / len(ref["point_indices"])
                                      if len(ref["point_indices"]) else "n/a (no fp32 correspondences)")
    return res


def bench_train_step(preset_name: str, data: str, repeats: int, threads: int, task_name: str = "teacher",
                     precision: str = "fp32") -> dict:
    """One trainer's step, timed by the project's training benchmark (``i2pbench bench train``,
    :func:`i2pbench.bench_train.time_trainers`); ``train_step_s`` excludes building the sample."""
    from i2pbench.bench_train import time_trainers

    torch.set_num_threads(threads)
    row = time_trainers(Path(data), [task_name], repeats, preset_name, precision=precision)[0]
    return {"task": task_name, "preset": preset_name, "precision": precision, "threads": threads,
            "train_step_s": row["compute_s"], "sample_build_s": row["sample_s"], "repeats": repeats}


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


def bench_conv(threads: int, repeats: int) -> list[dict]:
    """Throughput of the paper image backbone's 3x3 convolutions against a plain float32 matrix
    product, to show how close the direct convolution already is to the machine's float32 limit.
    Layers: 128 ch at 480x640 (decoder1_2[0]), 256 ch at 240x320, 512 ch at 120x160 (decoder3_2[0])."""
    import torch.nn.functional as F

    torch.set_num_threads(threads)
    torch.manual_seed(0)

    def med(f):
        f()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts)

    from torch.utils.flop_counter import FlopCounterMode

    rows = []
    with torch.no_grad():
        a = torch.randn(2048, 2048)
        gemm = 2048 ** 3 / med(lambda: a @ a) / 1e9
        rows.append({"op": "sgemm 2048^3", "fp32_gmac_s": gemm})
        # the work of the paper image backbone at inference (stride-2 fine map), counted by torch
        model = MATR(preset("paper")).eval()
        with FlopCounterMode(display=False) as fc:
            model.image_maps(torch.zeros(480, 640), 2, "fp32")
        gmac = fc.get_total_flops() / 2e9
        rows.append({"op": "paper image backbone", "gmac": gmac, "at_sgemm_rate_s": gmac / gemm})
        for c, h, w in ((128, 480, 640), (256, 240, 320), (512, 120, 160)):
            x, wt = torch.randn(1, c, h, w), torch.randn(c, c, 3, 3) * 0.02
            cl = x.contiguous(memory_format=torch.channels_last)
            xb, wb = cl.bfloat16(), wt.bfloat16()
            macs = c * c * 9 * h * w / 1e9
            conv = lambda a, b: (lambda: F.conv2d(a, b, padding=1))  # noqa: E731  (binds this layer's tensors)
            rows.append({"op": f"conv3x3 {c}ch {h}x{w}", "fp32_gmac_s": macs / med(conv(x, wt)),
                         "fp32_channels_last_gmac_s": macs / med(conv(cl, wt)),
                         "bf16_channels_last_gmac_s": macs / med(conv(xb, wb.contiguous(memory_format=torch.channels_last)))})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("forward")
    f.add_argument("--preset", default="paper")
    f.add_argument("--points", type=int, default=25000)
    f.add_argument("--repeats", type=int, default=5)
    f.add_argument("--threads", type=int, default=2)
    f.add_argument("--data", default=None, help="prepared folder: its largest test pair")
    f.add_argument("--fixture", default=None, help="or a reference fixture folder: its input.npz")
    f.add_argument("--precision", default="fp32", choices=["fp32", "bf16"], help="image backbone arithmetic")
    t = sub.add_parser("train-step")
    t.add_argument("--preset", default="cpu")
    t.add_argument("--data", required=True)
    t.add_argument("--repeats", type=int, default=5)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--task", default="teacher", help="teacher or teamatch (any registered trainer)")
    t.add_argument("--precision", default="fp32", choices=["fp32", "bf16"], help="forward arithmetic (autocast)")
    o = sub.add_parser("overfit", help="the collapse diagnostic of reports/teacher_cpu.md")
    o.add_argument("--data", required=True)
    o.add_argument("--lr", type=float, default=1e-4)
    o.add_argument("--steps", type=int, default=80)
    o.add_argument("--threads", type=int, default=2)
    c = sub.add_parser("conv", help="3x3 convolution throughput vs float32 GEMM (GMAC/s)")
    c.add_argument("--threads", type=int, default=2)
    c.add_argument("--repeats", type=int, default=5)
    m = sub.add_parser("match")
    m.add_argument("--checkpoint", required=True)
    m.add_argument("--data", required=True)
    m.add_argument("--pairs", type=int, default=6)
    m.add_argument("--repeats", type=int, default=3)
    m.add_argument("--threads", type=int, default=2)
    p = sub.add_parser("features", help="cross-view probe of frozen image descriptors (matr/feature_probe.py)")
    p.add_argument("--raw", required=True, help="a 7-Scenes-layout sequence folder (frame-NNNNNN.color/depth/pose)")
    p.add_argument("--frames", default="450-599", help="first-last frame numbers")
    p.add_argument("--gaps", default="5,15,30", help="frame gaps of the pairs")
    p.add_argument("--stride", type=int, default=10, help="first frames of the pairs, every N")
    p.add_argument("--candidates", default="xfeat,disk,resnet-fpn,trained:teacher-cpu-7scenes-mini-q5-lr")
    p.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    if a.cmd == "features":
        from .feature_probe import run_probe

        torch.set_num_threads(a.threads)
        first, last = (int(x) for x in a.frames.split("-"))
        rows = run_probe(Path(a.raw), range(first, last + 1), [int(g) for g in a.gaps.split(",")],
                         a.candidates.split(","), stride=a.stride)
        print(f"{'candidate':<44} {'gap':>4} {'pairs':>5} {'cells':>6} {'coarse %':>9} {'fine %':>7} "
              f"{'ms/img':>7} {'weights':>9}")
        for r in rows:
            print(f"{r['candidate']:<44} {r['gap']:>4} {r['pairs']:>5} {r['cells']:>6} {100 * r['coarse']:>9.1f} "
                  f"{100 * r['fine']:>7.1f} {r['ms_per_image']:>7.0f} {r['weights']:>9,}")
        return
    if a.cmd == "overfit":
        overfit(a.data, a.lr, a.steps, a.threads)
        return
    if a.cmd == "conv":
        for row in bench_conv(a.threads, a.repeats):
            print("  ".join(f"{k} {v:.1f}" if isinstance(v, float) else f"{v:<22}" for k, v in row.items()))
        return
    if a.cmd == "match":
        for name, value in bench_match(a.checkpoint, a.data, a.pairs, a.repeats, a.threads).items():
            print(f"{name:>24}: {value:.4f}" if isinstance(value, float) else f"{name:>24}: {value}")
        return
    res = bench_forward(a.preset, a.points, a.repeats, a.threads, a.data, a.precision, a.fixture) if a.cmd == "forward" else \
        bench_train_step(a.preset, a.data, a.repeats, a.threads, a.task, a.precision)
    for k, v in res.items():
        print(f"{k:>24}: {v:.3f}" if isinstance(v, float) else f"{k:>24}: {v}")


if __name__ == "__main__":
    main()
