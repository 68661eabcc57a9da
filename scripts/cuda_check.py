"""CUDA path of the teacher: same outputs as the reference fixture on the GPU, a few training steps,
and the paper preset's forward time. Prints figures; exits 1 when an equality check fails.

    python scripts/cuda_check.py [--fixture DIR] [--sample batch.pt]   # DIR: the reference fixture (default ../shared/fixtures/matr-reference, as in the tests)

``--sample`` is a training batch saved with ``torch.save(TeacherTask(...).sample(i, seed), path)``
(the data pipeline is CPU-side), so the GPU machine needs neither the dataset nor open3d.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from i2pbench_matchers.matr.inputs import MATRInput, image_node_masks
from i2pbench_matchers.matr.losses import LossConfig, teacher_loss
from i2pbench_matchers.matr.model import MATR, PRESETS
from i2pbench_matchers.matr.pyramid import build_pyramid
from i2pbench_matchers.matr.teacher import match_input

from i2pbench.patches import point_patches
from i2pbench.types import Intrinsics


def fixture_input(inp, out) -> MATRInput:
    levels = [out[f"gp_points_{i}"] for i in range(4)]
    gp = build_pyramid(inp["points"], inp["neighbor_limits"].tolist(), levels=levels)
    pp = point_patches(inp["points"], levels[-1])
    return MATRInput(inp["image"], inp["depth"], Intrinsics.from_matrix(inp["intrinsics"].astype(np.float64)), 1,
                     gp.points, gp.neighbors, gp.subsampling, gp.upsampling, image_node_masks(inp["depth"], (24, 32)),
                     pp.mask, pp.knn_indices, pp.knn_mask)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fixture", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "matr-reference"))
    ap.add_argument("--sample", default=None)
    ap.add_argument("--device", default="cuda")
    a = ap.parse_args()
    dev = a.device
    print("device:", torch.cuda.get_device_name(0) if dev.startswith("cuda") else "cpu", "torch", torch.__version__)
    sync = torch.cuda.synchronize if dev.startswith("cuda") else (lambda: None)
    fx = Path(a.fixture)
    sd = torch.load(fx / "state_dict.pt", map_location="cpu", weights_only=True)
    sd = sd.get("model", sd)
    inp, out = np.load(fx / "input.npz"), np.load(fx / "outputs.npz")
    model = MATR(PRESETS["fixture"])
    model.load_state_dict(sd, strict=True)
    model = model.to(dev).eval()
    x = fixture_input(inp, out)
    ok = True
    res = match_input(model, x, dev, coarse_k=5, coarse_threshold=0.85, fine_k=2, fine_threshold=0.5)
    coarse_same = np.array_equal(res["patch_pairs"][:, 0], out["img_node_corr_indices"]) and \
        np.array_equal(res["patch_pairs"][:, 1], out["pcd_node_corr_indices"])
    want = set(zip(out["fine_low_img_corr_indices"].tolist(), out["fine_low_pcd_corr_indices"].tolist()))
    got = set(zip((res["pixels_xy"][:, 1] * 640 + res["pixels_xy"][:, 0]).astype(int).tolist(),
                  res["point_indices"].tolist()))
    jacc = len(want & got) / max(1, len(want | got))
    print(f"coarse pairs equal the reference: {coarse_same}; fine pairs {len(got)} vs {len(want)}, Jaccard {jacc:.4f}")
    ok &= coarse_same and jacc > 0.99
    b = x.to_torch(dev)
    with torch.no_grad():
        f = model.encode(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"])
    for key in ("img_feats_c", "pcd_feats_c"):
        err = float((f[key].cpu() - torch.as_tensor(out[key])).abs().max())
        print(f"{key} max |cuda - reference| = {err:.2e}")
        ok &= err < 1e-4
    if a.sample:
        batch = torch.load(a.sample, weights_only=True)
        torch.manual_seed(0)
        m = MATR(PRESETS["cpu"]).to(dev)
        opt = torch.optim.Adam(m.parameters(), 1e-4)

        def to(v):
            return v.to(dev) if torch.is_tensor(v) else [t.to(dev) for t in v] if isinstance(v, list) else v

        bd = {k: ({kk: vv.to(dev) for kk, vv in v.items()} if k == "gt" else to(v)) for k, v in batch.items()}
        times = []
        for i in range(6):
            sync()
            t0 = time.perf_counter()
            feats = m(bd["image"], bd["feats"], bd["points"], bd["neighbors"], bd["subsampling"], bd["upsampling"])
            terms = teacher_loss(feats, bd, LossConfig(), torch.Generator().manual_seed(i))
            opt.zero_grad()
            terms["loss"].backward()
            opt.step()
            sync()
            times.append(time.perf_counter() - t0)
            print(f"cuda train step {i}: loss {float(terms['loss']):.4f} ({times[-1] * 1000:.0f} ms)")
        print(f"cpu-preset train step on CUDA: median {statistics.median(times[1:]) * 1000:.1f} ms")
    paper = MATR(PRESETS["paper"]).to(dev).eval()
    pb = fixture_input(inp, out).to_torch(dev)
    ts = []
    with torch.no_grad():
        for i in range(6):
            sync()
            t0 = time.perf_counter()
            paper.encode(pb["image"], pb["feats"], pb["points"], pb["neighbors"], pb["subsampling"], pb["upsampling"], 2)
            sync()
            ts.append(time.perf_counter() - t0)
    print(f"paper preset forward on CUDA (480x640, {len(inp['points'])} points): median {statistics.median(ts[1:]) * 1000:.1f} ms")
    print("CUDA CHECK", "PASSED" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
