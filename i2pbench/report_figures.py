"""Figures of evaluation results (matplotlib, PNG)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def occlusion_curves(entries, out_png: Path) -> Path:
    """IR and RR (the headline mean, over scenes by default) versus occlusion ratio, one line per
    method; runs with the same label (seeds) are averaged, with their standard deviation as bars."""
    import numpy as np

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for label in dict.fromkeys(e.label for e in entries):
        es = [e for e in entries if e.label == label]
        x = sorted({e.occlusion for e in es})
        style = "--" if es[0].oracle else "-"
        for ax, key in zip(axes, ("ir", "rr")):
            vals = [[100 * e.mean[key] for e in es if e.occlusion == lv] for lv in x]
            ax.errorbar(x, [np.mean(v) for v in vals], yerr=[np.std(v) for v in vals] if max(map(len, vals)) > 1
                        else None, fmt=style, marker="o", capsize=3, label=label + (" (oracle)" if es[0].oracle else ""))
    for ax, name in zip(axes, ("IR (%)", "RR (%)")):
        ax.set_xlabel("occlusion ratio")
        ax.set_ylabel(name)
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def error_cdfs(entries, out_png: Path) -> Path:
    """Cumulative share of pairs (all pairs; unregistered ones never reach the curve) vs RRE and RTE."""
    import pandas as pd

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for e in entries:
        df = pd.read_csv(e.eval_dir / "results.csv")
        n = len(df)
        for ax, key, scale in ((axes[0], "rre_deg", 1.0), (axes[1], "rte_m", 100.0)):
            v = np.sort(df[key].dropna().to_numpy() * scale)
            ax.step(np.concatenate([[0], v]), np.arange(len(v) + 1) / max(n, 1) * 100, where="post", label=e.label)
    axes[0].set_xlabel("RRE (degrees)")
    axes[1].set_xlabel("RTE (cm)")
    for ax in axes:
        ax.set_ylabel("pairs registered within (%)")
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 101)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def correspondence_view(entry, out_png: Path, max_lines: int = 300) -> Path:
    """The paper's Fig. 3 style: image (left) beside the cloud projected with the ground truth (right),
    correspondences drawn green when correct at 5 cm and red otherwise. Shows the pair of median IR."""
    import pandas as pd

    from .geometry import project_points, transform_points
    from .loader import PreparedPairs
    from .metrics import correspondence_residuals_m
    from .predict import load_prediction

    plt = _plt()
    df = pd.read_csv(entry.eval_dir / "results.csv")
    df = df[df["status"] == "ok"].sort_values("ir")
    if df.empty:
        raise ValueError(f"{entry.eval_dir}: no evaluated pair to show")
    pid = df.iloc[len(df) // 2]["pair_id"]
    run = entry.eval_dir.parent
    cfg = json.loads((run / "run.json").read_text())["config"]
    pairs = PreparedPairs(cfg["data"], cfg["split"], cfg["occlusion"])
    k = next(i for i, r in enumerate(pairs.rows) if r["pair_id"] == pid)
    pair, target = pairs.load(k)
    corr, _ = load_prediction(run / "predictions" / f"{pid}.npz")
    res = correspondence_residuals_m(corr.pixels, corr.points, target.depth, pair.intrinsics, target.cam_from_cloud)
    h, w = pair.image.shape[:2]
    cam = transform_points(target.cam_from_cloud, pair.points.astype(np.float64))
    px, front = project_points(cam, pair.intrinsics)
    canvas = np.zeros((h, 2 * w + 20, 3))
    canvas[:, :w] = pair.image / 255.0
    fig, ax = plt.subplots(figsize=(12, 4.4))
    ax.imshow(canvas)
    vis = front & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    ax.scatter(px[vis, 0] + w + 20, px[vis, 1], s=0.3, c=cam[vis, 2], cmap="bone")
    cpx, cfront = project_points(transform_points(target.cam_from_cloud, corr.points.astype(np.float64)), pair.intrinsics)
    rng = np.random.default_rng(0)
    sel = rng.choice(len(corr), min(max_lines, len(corr)), replace=False) if len(corr) else []
    for i in sel:
        if not cfront[i]:
            continue
        color = "lime" if res[i] < 0.05 else "red"
        ax.plot([corr.pixels[i, 0], cpx[i, 0] + w + 20], [corr.pixels[i, 1], cpx[i, 1]], color=color, lw=0.5, alpha=0.7)
    ax.set_xlim(0, 2 * w + 20)
    ax.set_ylim(h, 0)
    ax.axis("off")
    ax.set_title(f"{entry.label}{' (oracle)' if entry.oracle else ''}: {pid}, IR {100 * np.mean(res < 0.05):.1f}% "
                 f"of {len(corr)} (green: < 5 cm)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png


def learning_curves(runs: list[tuple[Path, str]], out_png: Path, smooth: int = 25, max_step: int = 0) -> Path:
    """Training curves of ``i2pbench train`` runs: every loss term of train_log.csv (running mean
    over ``smooth`` steps) and the validation metrics of val.csv, one colour per run; a fourth
    panel shows the regulariser's parts (``teach_*`` columns: TeaMatch) when a run logs them.
    ``max_step`` > 0 shows only steps up to it (e.g. the common first steps of two runs)."""
    import pandas as pd

    plt = _plt()
    logs = [pd.read_csv(Path(run) / "train_log.csv") for run, _ in runs]
    if max_step:
        logs = [log[log["step"] <= max_step] for log in logs]
    extra = sorted({c for log in logs for c in log.columns if c.startswith("teach_") and c != "teach_skipped"})
    fig, axes = plt.subplots(1, 4 if extra else 3, figsize=(17 if extra else 13, 3.6))
    for i, ((run, label), log) in enumerate(zip(runs, logs)):
        colour = f"C{i}"
        for term, style in zip(extra, ("-", "--", ":", "-.")):
            if term in log:
                axes[3].plot(log["step"], log[term].rolling(smooth, min_periods=1).mean(), style, color=colour,
                             label=f"{label} {term[len('teach_'):]}")
        for term, style in (("loss", "-"), ("coarse", "--"), ("fine", ":"), ("pose", "-.")):
            if term in log and log[term].abs().sum() > 0:
                axes[0].plot(log["step"], log[term].rolling(smooth, min_periods=1).mean(), style, color=colour,
                             label=f"{label} {term}")
        if "fine_recall" in log:
            axes[1].plot(log["step"], 100 * log["fine_recall"].rolling(smooth, min_periods=1).mean(), color=colour,
                         label=f"{label} fine recall")
        val = Path(run) / "val.csv"
        if val.is_file():
            v = pd.read_csv(val)
            for key, style in (("ir", "-o"), ("fmr", "--s"), ("rr", "-^"), ("pir", ":d")):
                if key in v:
                    axes[2].plot(v["step"], 100 * v[key], style, color=colour, ms=4, label=f"{label} {key.upper()}")
    if not axes[2].lines:
        axes[2].text(0.5, 0.5, "no validation in these runs\n(--val-pairs 0)", ha="center", va="center",
                     transform=axes[2].transAxes, color="0.4")
    axes[0].set_ylabel("loss (running mean)")
    axes[1].set_ylabel("fine recall (%)")
    axes[2].set_ylabel("validation (%)")
    if extra:
        axes[3].set_ylabel("regulariser parts (running mean)")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=6)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
