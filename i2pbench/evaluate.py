"""``evaluate``: cached predictions -> per-pair metrics and summaries. Never runs a matcher.

Writes ``RUN/eval-<key>/results.csv`` (one row per pair, columns in :mod:`i2pbench.results_schema`),
``summary.json`` (per-scene values, the mean over scenes - the published convention - and the mean
over pairs; ``mean`` is the one the card's ``evaluation.aggregate`` names) and ``eval.json`` (the
evaluation settings). ``<key>`` hashes the settings, so changing a RANSAC setting re-runs only this
step. A pair with no prediction, a failed or unreadable prediction, or prepared files that disagree
with their manifest row (``bad_input``) counts as IR = 0, not registered, with its status in
``results.csv``. The patch ground truth behind PIR is cached per pair in ``DATA/cache/patch-gt/``
(content-keyed; the run's own ``cache/`` when the data folder is read-only), so it is computed once
per benchmark and set of point nodes, not once per run.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
from pathlib import Path

import numpy as np

from .console import progress_bar
from .files import FrameError, atomic_write_bytes, atomic_write_json, atomic_write_text
from .loader import PairInputError, PreparedPairs
from .metrics import (
    correspondence_residuals_m,
    inlier_ratio,
    patch_inlier_ratio,
    rmse_m,
    rotation_error_deg,
    rotation_error_raw_deg,
    translation_error_m,
)
from .pose import solve
from .predict import load_prediction
from .results_schema import COLUMNS, aggregate, failed_row, headline_mean


def eval_settings(protocol, solver: str, ransac_seeds: int) -> dict:
    """The settings an evaluation depends on (its folder key hashes them). The headline mean
    (``aggregate``) is not among them: it only picks which mean the summary calls ``mean``."""
    ev = protocol.evaluation
    return {
        "solver": solver, "ransac_seeds": int(ransac_seeds),
        "inlier_threshold_m": ev.inlier_threshold_m, "fmr_threshold": ev.fmr_threshold,
        "rmse_threshold_m": ev.rmse_threshold_m, "pnp_reprojection_px": ev.pnp_reprojection_px,
        "pnp_max_iterations": ev.pnp_max_iterations, "pnp_confidence": ev.pnp_confidence,
    }


PATCH_CACHE_VERSION = 1   # bump when patch_ground_truth changes what it returns


def patch_pairs_ground_truth(pair, target, nodes, protocol, cache_dir: Path | None = None) -> np.ndarray:
    """(G, 2) ground-truth (global image node, point node) pairs of one pair, from
    :func:`i2pbench.patches.patch_ground_truth` (~0.5-1 s on a 7-Scenes pair) or from ``cache_dir``.

    The cache is content-keyed: its file name hashes every input (depth, cloud, nodes, intrinsics,
    pose, the card's patch settings), so a changed input can never be served a stale answer, and it
    is written atomically, so a killed evaluation never leaves a half file that looks finished.
    An unreadable cache file is recomputed and replaced.
    """
    from .patches import patch_ground_truth

    inp = protocol.input
    settings = (tuple(inp.patch_grid), inp.patch_levels, inp.patch_pixel_stride, inp.patch_points, inp.patch_min_points)
    path = None
    if cache_dir is not None:
        h = hashlib.sha256(repr((PATCH_CACHE_VERSION, settings, pair.intrinsics)).encode())
        for a in (target.depth, pair.points, nodes, target.cam_from_cloud):
            a = np.ascontiguousarray(a)
            h.update(repr((a.dtype.str, a.shape)).encode())
            h.update(a.tobytes())
        path = Path(cache_dir) / f"{h.hexdigest()[:32]}.npz"
        if path.is_file():
            try:
                with np.load(path, allow_pickle=False) as z:
                    return z["pairs"]
            except Exception:   # truncated or corrupt: recompute below
                pass
    gt = patch_ground_truth(target.depth, pair.points, nodes, pair.intrinsics, target.cam_from_cloud,
                            *settings)
    pairs = np.stack([gt["img_node"], gt["pcd_node"]], 1).astype(np.int64)
    if path is not None:
        buf = io.BytesIO()
        np.savez(buf, pairs=pairs)
        try:
            atomic_write_bytes(path, buf.getvalue())
        except OSError:   # a read-only run folder: the value is the same, only the next evaluation pays again
            pass
    return pairs


def patch_cache_dir(data: Path, run: Path) -> Path:
    """Where evaluation keeps the patch ground truth: ``DATA/cache/patch-gt/`` beside the prepared
    pairs, so every run on a benchmark whose matcher has the same point nodes (every teacher and
    TeaMatch checkpoint, every occlusion seed once) reuses it; ``RUN/cache/patch-gt/`` when the
    data folder is read-only. Safe to share: a file's name hashes everything it was computed from.
    """
    shared = data / "cache" / "patch-gt"
    try:
        shared.mkdir(parents=True, exist_ok=True)
    except OSError:
        return run / "cache" / "patch-gt"
    return shared if os.access(shared, os.W_OK) else run / "cache" / "patch-gt"


def patch_metrics(corr, pair, target, protocol, cache_dir: Path | None = None) -> dict:
    """PIR and PMR (PIR >= 0.1; also > 0, >= 0.3, >= 0.5 as the reference prints) when the prediction
    carries ``patch_pairs`` (P, 2) = (global image node, point node); NaN otherwise. Point nodes are
    the prediction's ``pcd_nodes`` when given, else the harness's own grid subsampling. The patch
    ground truth comes from ``cache_dir`` when it holds it (see :func:`patch_pairs_ground_truth`)."""
    if "patch_pairs" not in corr.extras:
        return {"pir": np.nan, "pmr": np.nan}
    from .patches import point_nodes

    inp = protocol.input
    nodes = corr.extras.get("pcd_nodes")
    if nodes is None:
        nodes = point_nodes(pair.points, inp.node_base_voxel_m, inp.node_stages)[-1]
    gt = patch_pairs_ground_truth(pair, target, nodes, protocol, cache_dir)
    pir = patch_inlier_ratio(corr.extras["patch_pairs"], gt)
    return {"pir": pir, "pmr": float(pir >= 0.1), "pmr_gt0": float(pir > 0), "pmr_03": float(pir >= 0.3),
            "pmr_05": float(pir >= 0.5)}


def evaluate_pair(corr, pair, target, s: dict, protocol=None, patch_cache: Path | None = None) -> dict:
    """Metrics of one pair under settings ``s`` (see :func:`eval_settings`); PIR needs ``protocol``
    (its patch settings) and reads / fills ``patch_cache`` (see :func:`patch_pairs_ground_truth`)."""
    res = correspondence_residuals_m(corr.pixels, corr.points, target.depth, pair.intrinsics, target.cam_from_cloud)
    ir = inlier_ratio(res, s["inlier_threshold_m"])
    row = {"n_corr": len(corr), "ir": ir, "fmr": float(ir >= s["fmr_threshold"])}
    if protocol is not None:
        row.update(patch_metrics(corr, pair, target, protocol, patch_cache))
    registered, rre, rre_raw, rte, rmse, fails = [], [], [], [], [], []
    for seed in range(max(1, s["ransac_seeds"])):
        pose = solve(s["solver"], corr.pixels, corr.points, pair.intrinsics, seed=seed,
                     reprojection_px=s["pnp_reprojection_px"], max_iterations=s["pnp_max_iterations"],
                     confidence=s["pnp_confidence"])
        if not pose.success:
            registered.append(0.0)
            fails.append(pose.reason)
            continue
        e = rmse_m(pair.points, target.cam_from_cloud, pose.cam_from_cloud)
        rmse.append(e)
        ok = e < s["rmse_threshold_m"]
        registered.append(float(ok))
        if ok:
            rre.append(rotation_error_deg(target.cam_from_cloud[:3, :3], pose.cam_from_cloud[:3, :3]))
            rre_raw.append(rotation_error_raw_deg(target.cam_from_cloud[:3, :3], pose.cam_from_cloud[:3, :3]))
            rte.append(translation_error_m(target.cam_from_cloud[:3, 3], pose.cam_from_cloud[:3, 3]))
    row.update({
        "rr": float(np.mean(registered)), "rr_std": float(np.std(registered)),
        "rr_by_seed": " ".join(str(int(v)) for v in registered),
        "rre_deg": float(np.mean(rre)) if rre else np.nan, "rte_m": float(np.mean(rte)) if rte else np.nan,
        "rre_raw_deg": float(np.mean(rre_raw)) if rre_raw else np.nan,   # the reference's formula
        "rmse_m": float(np.median(rmse)) if rmse else np.nan,
        "pnp_failures": len(fails), "pnp_failure": fails[0] if fails else "",
    })
    return row


def score_pair(run: Path, pairs: PreparedPairs, k: int, s: dict, patch_cache: Path | None = None) -> dict:
    """The results row of pair ``k`` of a run: its cached prediction scored under settings ``s``.

    Reads only what scoring needs (the prediction, the depth, the cloud; never the colour image).
    A missing, failed or unreadable prediction, or prepared files that disagree with their
    manifest row (status ``bad_input``, the reason in ``error``), give the failed values (IR 0,
    not registered): counted, never a crash and never a silently wrong number.
    """
    meta = pairs.rows[k]
    pid = meta["pair_id"]
    row = {"pair_id": pid, "scene": meta["scene"], "overlap": meta["overlap"]}
    path = run / "predictions" / f"{pid}.npz"
    t0 = time.perf_counter()
    error = ""
    try:
        corr, pinfo = load_prediction(path)
        status = "ok"
    except FileNotFoundError:
        status = "failed" if (run / "predictions" / f"{pid}.error.json").is_file() else "missing"
    except Exception:
        status = "unreadable"
    if status == "ok":
        try:
            pair, target = pairs.load(k, color=False)
        except (PairInputError, FrameError, OSError) as exc:
            status, error = "bad_input", str(exc)
    if status == "ok":
        row |= {"status": "ok", "error": "", **evaluate_pair(corr, pair, target, s, pairs.protocol, patch_cache),
                "matcher_time_s": pinfo["time_s"], "peak_mem_mb": pinfo["peak_mem_mb"],
                "peak_rss_mb": pinfo["peak_rss_mb"]}
    else:
        row |= {"status": status, **failed_row(s["ransac_seeds"]), "error": error}
    row["harness_time_s"] = time.perf_counter() - t0
    return row


EVAL_FORMAT = 2   # bump when what evaluate writes changes, so older evaluations are redone


def inputs_fingerprint(run: Path, pairs: PreparedPairs) -> str:
    """sha256 of what an evaluation reads besides its settings: the manifest, the card, the results
    columns, and the name, size and modification time of every prediction file and of every depth
    and cloud file it scores with (a re-run of ``eval`` that rewrote nothing keeps them; one that
    re-predicted a pair, or an edited prepared file, changes them)."""
    h = hashlib.sha256(repr((EVAL_FORMAT, [c.name for c in COLUMNS])).encode())
    for f in (pairs.folder / "pairs.jsonl", pairs.folder / "protocol.toml"):
        h.update(f.read_bytes() if f.is_file() else b"-")
    pred = run / "predictions"
    files = sorted(pred.iterdir()) if pred.is_dir() else []
    # and the prepared files scoring reads (depth, cloud): an edited file is a changed input
    files += sorted({pairs.folder / r[k] for r in pairs.rows for k in ("depth_file", "cloud_file")})
    for f in files:
        try:
            st = f.stat()
            h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
        except OSError:
            h.update(f"{f.name}:absent;".encode())
    return h.hexdigest()


def _up_to_date(out: Path, inputs: str) -> bool:
    try:
        have = json.loads((out / "eval.json").read_text())
    except (OSError, ValueError):
        return False
    return have.get("inputs_sha256") == inputs and (out / "results.csv").is_file() and (out / "summary.json").is_file()


def evaluate(run: str | Path, solver: str = "opencv", ransac_seeds: int = 1, show_progress: bool = True) -> Path:
    """Evaluate the cached predictions of a run folder. Returns the ``eval-<key>`` folder."""
    import pandas as pd

    run = Path(run)
    info = json.loads((run / "run.json").read_text())
    cfg = info["config"]
    pairs = PreparedPairs(cfg["data"], cfg["split"], cfg["occlusion"])
    s = eval_settings(pairs.protocol, solver, ransac_seeds)
    key = hashlib.sha256(json.dumps(s, sort_keys=True).encode()).hexdigest()[:10]
    out = run / f"eval-{solver}-{key}"
    inputs = inputs_fingerprint(run, pairs)
    if _up_to_date(out, inputs):
        return out   # nothing it reads changed: its files (and their times) are left alone
    cache = patch_cache_dir(Path(cfg["data"]), run)
    rows = []
    progress = progress_bar(show_progress)
    with progress:
        task = progress.add_task("evaluate", total=len(pairs))
        for k in range(len(pairs)):
            rows.append(score_pair(run, pairs, k, s, cache))
            progress.advance(task)
    if not rows:
        raise ValueError(f"{cfg['data']}: split {cfg['split']!r} has no pairs; nothing to evaluate")
    df = pd.DataFrame(rows)
    schema = [c.name for c in COLUMNS]   # the schema's order, then anything evaluate_pair adds beyond it
    df = df[[c for c in schema if c in df.columns] + [c for c in df.columns if c not in schema]]
    headline = pairs.protocol.evaluation
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "results.csv", df.to_csv(index=False))
    summary = {
        "run": str(run), "protocol": cfg["protocol"], "split": cfg["split"], "occlusion": cfg["occlusion"],
        "matcher": cfg["matcher"], "oracle": info.get("oracle", False), "settings": s,
        "pairs": int(len(df)), "status": {k: int(v) for k, v in df["status"].value_counts().items()},
        "matcher_time_s_median": float(df["matcher_time_s"].median()) if df["matcher_time_s"].notna().any() else None,
        "peak_mem_mb_max": float(df["peak_mem_mb"].max()) if df["peak_mem_mb"].notna().any() else None,
        "peak_rss_mb_max": float(df["peak_rss_mb"].max()) if df["peak_rss_mb"].notna().any() else None,
        "harness_time_s_median": float(df["harness_time_s"].median()),
        "aggregate": headline.aggregate,
    } | aggregate(df)
    summary["mean"] = summary[headline.summary_key]   # the card's headline mean (tables use it)
    # RR of each RANSAC repeat (the headline mean), then its mean and spread across repeats
    seeds = np.array([[int(x) for x in str(v).split()] for v in df["rr_by_seed"]], float)
    pairs_by_scene = df.groupby("scene").size().to_dict()
    per_seed = [headline_mean({sc: seeds[(df["scene"] == sc).to_numpy(), k].mean() for sc in pairs_by_scene},
                              pairs_by_scene, headline.aggregate) for k in range(seeds.shape[1])]
    summary["rr_over_ransac_seeds"] = {"per_seed": per_seed, "mean": float(np.mean(per_seed)),
                                       "std": float(np.std(per_seed))}
    atomic_write_json(out / "summary.json", summary)
    atomic_write_json(out / "eval.json", s | {"inputs_sha256": inputs})
    return out
