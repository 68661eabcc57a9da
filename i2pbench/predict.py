"""``predict``: run a matcher over the pairs of a prepared split and cache one ``.npz`` per pair.

Run folder::

    RUN/run.json                          what produced it (protocol, data, split, occlusion, matcher,
                                          params, checkpoint sha256, git revision, package versions)
    RUN/predictions/<pair_id>.npz         pixels (M, 2) (x, y), points (M, 3), scores (M,), extra_* arrays,
                                          time_s (matcher only; CUDA-synchronised on GPU), peak_mem_mb
                                          (CUDA peak on GPU, traced Python heap on CPU), peak_rss_mb
                                          (the process's peak resident set while matching; Linux)
    RUN/predictions/<pair_id>.error.json  a pair whose matcher raised (counted as failed by evaluate)

Each ``.npz`` is written to a temporary name and renamed, so a killed run leaves no truncated file
that looks finished; a rerun skips pairs whose ``.npz`` loads and redoes the rest (failed, missing
or unreadable ones). A folder made with another configuration is refused unless ``overwrite``.
"""

from __future__ import annotations

import io
import json
import platform
import subprocess
import time
import traceback
import tracemalloc
from importlib import metadata
from pathlib import Path

import numpy as np

from .console import progress_bar
from .files import atomic_write_bytes, atomic_write_json, file_sha256
from .loader import PreparedPairs
from .matcher import create_matcher
from .types import Correspondences

PREDICTION_KEYS = ("pixels", "points", "scores")


class RunConfigMismatch(Exception):
    """The run folder holds predictions made with another configuration."""


class EmptySplitError(ValueError):
    """The requested split of the prepared folder has no pairs."""


def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    try:  # the OpenCV library that runs PnP (wheels differ in name; P3P differs between 4.x and 5.x)
        import cv2

        out["cv2"] = cv2.__version__
    except ImportError:
        pass
    for name in ("i2pbench", "numpy", "scipy", "opencv-python-headless", "pycolmap", "open3d", "torch"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def save_prediction(path: Path, corr: Correspondences, time_s: float, peak_mem_mb: float,
                    peak_rss_mb: float = float("nan")) -> None:
    buf = io.BytesIO()
    extras = {f"extra_{k}": np.asarray(v) for k, v in corr.extras.items()}
    np.savez(buf, pixels=corr.pixels, points=corr.points, scores=corr.scores,
             time_s=np.float64(time_s), peak_mem_mb=np.float64(peak_mem_mb), peak_rss_mb=np.float64(peak_rss_mb),
             **extras)
    atomic_write_bytes(path, buf.getvalue())


def load_prediction(path: Path) -> tuple[Correspondences, dict]:
    """Read one cached prediction; raises (ValueError, OSError, ...) when it is unreadable or truncated."""
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in PREDICTION_KEYS if k not in z.files]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing}")
        corr = Correspondences(z["pixels"], z["points"], z["scores"],
                               {k[6:]: z[k] for k in z.files if k.startswith("extra_")}).check()
        info = {"time_s": float(z["time_s"]), "peak_mem_mb": float(z["peak_mem_mb"]),
                # predictions made before the resident set was recorded have none
                "peak_rss_mb": float(z["peak_rss_mb"]) if "peak_rss_mb" in z.files else float("nan")}
    return corr, info


def run_config(data: Path, split: str, occlusion: float, matcher: str, params: dict,
               checkpoint: str | None, protocol) -> dict:
    return {
        "protocol": {"name": protocol.name, "version": protocol.version,
                     "input_hash": protocol.section_hash("dataset", "split", "pairs", "input")},
        "data": str(Path(data).resolve()),
        "split": split,
        "occlusion": float(occlusion),
        "matcher": {"name": matcher, "params": params,
                    "checkpoint": str(checkpoint) if checkpoint else None,
                    "checkpoint_sha256": file_sha256(checkpoint) if checkpoint else None},
    }


def reset_peak_rss() -> bool:
    """Start a new peak of this process's resident set (Linux: "5" to /proc/self/clear_refs resets
    VmHWM). False where that is not possible (another OS, a locked-down /proc)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float:
    """This process's peak resident set since the last :func:`reset_peak_rss` (VmHWM, MiB); NaN
    where /proc/self/status has none. Unlike tracemalloc it sees torch's allocations."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _timed_match(matcher, pair, target, device: str):
    """(correspondences, seconds, peak_mem_mb, peak_rss_mb) of one ``match`` call."""
    rss_ok = reset_peak_rss()
    sync = None
    if device.startswith("cuda"):
        import torch

        sync = torch.cuda.synchronize
        torch.cuda.reset_peak_memory_stats()
        sync()
    tracemalloc.start()
    t0 = time.perf_counter()
    corr = matcher.match(pair, target) if matcher.uses_ground_truth else matcher.match(pair)
    if sync:
        sync()
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    if sync:
        import torch

        peak = torch.cuda.max_memory_allocated()
    return corr, elapsed, peak / 2**20, peak_rss_mb() if rss_ok else float("nan")


def predict(
    data: str | Path, matcher, out: str | Path, params: dict | None = None, split: str = "test",
    occlusion: float = 0.0, checkpoint: str | None = None, device: str = "cpu", overwrite: bool = False,
    fail_fast: bool = False, shard: tuple[int, int] = (0, 1), show_progress: bool = True,
) -> Path:
    """Predict correspondences for every pair of ``split`` (or this shard's share of them).

    Args:
        data: prepared folder. matcher: registered matcher name, or a Matcher instance (not yet set up).
        out: run folder.
        params: matcher parameters. occlusion: cloud occlusion ratio (docs/teamatch.md).
        checkpoint: weights file handed to the matcher as ``checkpoint`` (hashed into run.json).
        shard: (i, n) - this process handles pairs i, i + n, i + 2n, ...

    Returns:
        the run folder.
    """
    out = Path(out)
    params = dict(params or {})
    if isinstance(matcher, str):
        # the plug-in checks and casts its parameters here, before any work (unknown names, types)
        m = create_matcher(matcher, **(params | ({"checkpoint": checkpoint} if checkpoint else {})))
    else:
        m = matcher
    # run.json records the values the matcher runs with (cast; JSON types, so a rerun compares equal)
    params = json.loads(json.dumps({k: v for k, v in getattr(m, "params", {}).items() if k != "checkpoint"}))
    pairs = PreparedPairs(data, split, occlusion, depth_to_matcher=True if m.uses_query_depth else None)
    if len(pairs) == 0:
        raise EmptySplitError(f"{data}: split {split!r} has no pairs (see its summary.json); nothing to predict")
    missing = pairs.missing_files()
    if missing:  # said once, before any work, rather than as a column of failed pairs
        raise FileNotFoundError(f"{data}: {len(missing)} file(s) named by pairs.jsonl are missing, e.g. "
                                f"{', '.join(missing[:3])}; rerun `i2pbench prepare` into this folder to restore them")
    config = run_config(Path(data), split, occlusion, m.name, params, checkpoint, pairs.protocol)
    run_json = out / "run.json"
    if run_json.is_file():
        have = json.loads(run_json.read_text())
        if have.get("config") != config:
            if not overwrite:
                raise RunConfigMismatch(f"{out} holds predictions of another configuration "
                                        f"({have.get('config')}); pass --overwrite or another --out")
            for f in (out / "predictions").glob("*"):
                f.unlink()
    m.setup(device)
    atomic_write_json(run_json, {"config": config, "oracle": bool(m.uses_ground_truth),
                                 "query_depth": bool(pairs.depth_to_matcher),
                                 "description": m.description, "git_revision": git_revision(),
                                 "versions": package_versions(), "device": device})
    pred_dir = out / "predictions"
    pred_dir.mkdir(parents=True, exist_ok=True)
    i_shard, n_shard = shard
    mine = [k for k in range(len(pairs)) if k % n_shard == i_shard]
    progress = progress_bar(show_progress)
    with progress:
        task = progress.add_task(f"predict {m.name}", total=len(mine))
        for k in mine:
            pid = pairs.rows[k]["pair_id"]
            path = pred_dir / f"{pid}.npz"
            err = pred_dir / f"{pid}.error.json"
            if path.is_file():
                try:
                    load_prediction(path)
                    progress.advance(task)
                    continue
                except Exception:  # truncated or corrupt: redo
                    path.unlink()
            try:
                pair, target = pairs.load(k)
                corr, elapsed, peak_mb, rss_mb = _timed_match(m, pair, target, device)
                corr.check()
                save_prediction(path, corr, elapsed, peak_mb, rss_mb)
                if err.is_file():
                    err.unlink()
            except Exception as exc:
                if fail_fast:
                    raise
                atomic_write_json(err, {"pair_id": pid, "error": f"{type(exc).__name__}: {exc}",
                                        "traceback": traceback.format_exc(limit=8)})
            progress.advance(task)
    return out
