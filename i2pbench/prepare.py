"""``prepare``: raw RGB-D sequences -> fragments, images and a pairs manifest.

Output folder (the 2D3D-MATR reference layout under ``data/``, so ``--export-matr-metadata`` only
adds the pickles)::

    OUT/
      protocol.toml                 copy of the card used
      pairs.jsonl                   one JSON object per pair (sorted by pair_id; byte-identical on rerun)
      summary.json                  frames read / skipped by reason, fragments, pairs per split, histogram
      timings.json                  wall time per stage (not part of the deterministic outputs)
      data/<scene>/camera-intrinsics.txt
      data/<scene>/<seq>/color_XXXXXX.{png,jpg}, depth_XXXXXX.png     the image of each window
      data/<scene>/<seq>/cloud_bin_XXXXXX.npy (float32 (N, 3)), .pose.txt (world_from_fragment)
      metadata/{train,val,test}-full.pkl                              with --export-matr-metadata
      cache/                        per-sequence frame checks and per-image overlaps (resume)

``XXXXXX`` is the raw frame number of the window's first frame. Every step is resumable: a
fragment is reused when its sidecar ``.json`` carries the same key (frames, poses' source files
and fusion parameters), overlaps are cached per image, and the manifest and summary are written
last with an atomic rename.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .datasets import discover
from .geometry import backproject_depth, invert_rigid
from .io import (
    FrameError, atomic_save_npy, atomic_write_bytes, atomic_write_json, atomic_write_text,
    depth_to_metres, file_sha256, format_matrix, read_color, read_depth_raw, read_pose,
)

from .overlap import FragmentIndex
from .protocol import Protocol
from .types import FrameRef, Intrinsics, SequenceRef, SkipRecord

SPLITS = ("train", "val", "test")
HIST_BINS = [round(0.1 * i, 1) for i in range(11)]


class PrepareError(Exception):
    """Prepare cannot produce any usable output (the message says why)."""


# ----------------------------------------------------------------------------------------------
# stage 1: frame checks


def _file_signature(paths: Iterable[Path | None]) -> list:
    sig = []
    for p in paths:
        if p is None:
            sig.append(None)
            continue
        try:
            st = p.stat()
            sig.append([p.name, st.st_size, st.st_mtime_ns])
        except OSError:
            sig.append([p.name, None])
    return sig


def load_frame_pose(ref: FrameRef) -> np.ndarray:
    """The frame's ``world_from_cam``; raises FrameError (missing_pose / bad_pose)."""
    if ref.pose_file is not None:
        return read_pose(ref.pose_file)
    if ref.pose is not None:
        return ref.pose
    if ref.pose_error:
        raise FrameError("bad_pose", ref.pose_source, ref.pose_error)
    expected = ref.pose_source or (
        str(ref.depth_file).replace(".depth.png", ".pose.txt") if ref.depth_file else f"frame {ref.index}")
    raise FrameError("missing_pose", expected)


def check_frame(ref: FrameRef, intrinsics: Intrinsics, depth_scale: float, max_depth_m: float) -> dict:
    """Read every file of a frame and say whether it is usable.

    Returns:
        ``{"index", "ok": True, "pose": 4x4 list}`` or ``{"index", "ok": False, "reason", "file", "detail"}``.
    """
    try:
        if ref.color_file is None:
            raise FrameError("missing_color", f"frame {ref.index:06d} colour (.color.png/.color.jpg)")
        if ref.depth_file is None:
            raise FrameError("missing_depth", f"frame {ref.index:06d} depth (.depth.png)")
        pose = load_frame_pose(ref)
        color = read_color(ref.color_file)
        raw = read_depth_raw(ref.depth_file)
        for name, arr, path in (("colour", color, ref.color_file), ("depth", raw, ref.depth_file)):
            if arr.shape[:2] != (intrinsics.height, intrinsics.width):
                raise FrameError("wrong_size", path, f"{name} is {arr.shape[1]}x{arr.shape[0]}, "
                                 f"expected {intrinsics.width}x{intrinsics.height}")
        if not np.any(depth_to_metres(raw, depth_scale, max_depth_m) > 0):
            raise FrameError("empty_depth", ref.depth_file, "no valid depth pixel")
    except FrameError as exc:
        return {"index": ref.index, "ok": False, "reason": exc.reason, "file": exc.file, "detail": exc.detail}
    return {"index": ref.index, "ok": True, "pose": pose.tolist()}


def _check_frame_task(args) -> dict:
    return check_frame(*args)


# ----------------------------------------------------------------------------------------------
# stage 2: windows and fusion


@dataclass
class Window:
    """25 consecutive valid frames of one split segment.

    Its first frame is the query image (the reference rule). ``queries`` lists the positions in
    ``frames`` used as query images: ``[0]`` by default; a card's ``train_query_stride = k`` adds
    every k-th frame of a train window (see :func:`query_positions`).
    """

    scene: str
    sequence: str
    split: str
    frames: list[FrameRef]
    poses: list[np.ndarray]
    intrinsics: Intrinsics
    queries: list[int] = field(default_factory=lambda: [0])
    key: str = ""
    content: str = ""        # sha256 of the fragment file as written (overlap caches key on it)
    n_points: int = 0
    ok: bool = False

    @property
    def first(self) -> int:
        return self.frames[0].index

    @property
    def rel_dir(self) -> str:
        return f"data/{self.scene}/{self.sequence}"

    @property
    def cloud_file(self) -> str:
        return f"{self.rel_dir}/cloud_bin_{self.first:06d}.npy"

    def image_file_at(self, pos: int) -> str:
        ext = Path(self.frames[pos].color_file).suffix
        return f"{self.rel_dir}/color_{self.frames[pos].index:06d}{ext}"

    def depth_file_at(self, pos: int) -> str:
        return f"{self.rel_dir}/depth_{self.frames[pos].index:06d}.png"

    @property
    def image_file(self) -> str:
        return self.image_file_at(0)

    @property
    def depth_file(self) -> str:
        return self.depth_file_at(0)


def query_positions(split: str, n_frames: int, pairs_cfg: dict) -> list[int]:
    """Positions in a window of its query images.

    The reference uses the first frame of each window (``image_frame = "first"``). For training
    splits only, ``train_query_stride = k`` (k > 0) makes frames 0, k, 2k, ... of the window query
    images too, each paired with the fragments of its segment by the same overlap rule; val and
    test keep the first frame, so their pairs (and numbers) stay the reference's.
    """
    rule = pairs_cfg.get("image_frame", "first")
    if rule != "first":
        raise ValueError(f"protocol [pairs] image_frame = {rule!r}: only \"first\" is supported "
                         "(use train_query_stride for more training queries)")
    stride = pairs_cfg.get("train_query_stride", 0)
    if not isinstance(stride, int) or isinstance(stride, bool) or stride < 0:
        raise ValueError(f"protocol [pairs] train_query_stride = {stride!r}: expected an integer >= 0")
    if split != "train" or stride == 0:
        return [0]
    return list(range(0, n_frames, stride))


def build_windows(seq: SequenceRef, checks: dict[int, dict], frames_per_window: int,
                  drop_partial: bool, pairs_cfg: dict | None = None) -> tuple[list[Window], int]:
    """Cut a sequence into windows of consecutive valid frames that never cross a split boundary.

    Returns:
        windows, and the number of valid frames left in dropped partial windows.
    """
    pairs_cfg = pairs_cfg or {}
    windows: list[Window] = []
    dropped = 0
    segment: list[FrameRef] = []
    segment_split: str | None = None

    def flush():
        nonlocal dropped
        for start in range(0, len(segment), frames_per_window):
            chunk = segment[start:start + frames_per_window]
            if len(chunk) < frames_per_window and drop_partial:
                dropped += len(chunk)
                continue
            poses = [np.asarray(checks[f.index]["pose"]) for f in chunk]
            windows.append(Window(seq.scene, seq.sequence, segment_split, chunk, poses, seq.intrinsics,
                                  query_positions(segment_split, len(chunk), pairs_cfg)))

    for ref in seq.frames:
        split = seq.split_of_frame.get(ref.index)
        if split != segment_split:
            if segment:
                flush()
            segment, segment_split = [], split
        if split is None or not checks[ref.index]["ok"]:
            continue
        segment.append(ref)
    if segment:
        flush()
    return windows, dropped


def _window_key(w: Window, pairs_cfg: dict, dataset_cfg: dict) -> str:
    payload = {
        "frames": [[f.index, _file_signature([f.depth_file, f.color_file, f.pose_file])] for f in w.frames],
        "poses": [p.tolist() for p in w.poses],
        "intrinsics": w.intrinsics.matrix.tolist(),
        "fusion": {k: pairs_cfg.get(k) for k in ("fusion", "fusion_pixel_stride", "tsdf_voxel_m", "voxel_size_m")},
        "depth": {k: dataset_cfg.get(k) for k in ("depth_scale", "max_depth_m")},
    }
    if w.queries != [0]:  # only then: folders prepared before the option keep their keys
        payload["queries"] = w.queries
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20]


def _fuse_task(args) -> dict:
    """Fuse one window and write its fragment, pose and image files (worker process)."""
    w, out, pairs_cfg, dataset_cfg = args
    from .fragments import fuse_backproject, fuse_tsdf

    out = Path(out)
    scale, max_d = float(dataset_cfg.get("depth_scale", 1000.0)), float(dataset_cfg.get("max_depth_m", 6.0))
    raws = [read_depth_raw(f.depth_file) for f in w.frames]
    if pairs_cfg.get("fusion", "backproject") == "tsdf":
        pts = fuse_tsdf(raws, w.poses, w.intrinsics, float(pairs_cfg["voxel_size_m"]),
                        float(pairs_cfg.get("tsdf_voxel_m", 0.0125)), scale, max_d)
    else:
        depths = [depth_to_metres(r, scale, max_d) for r in raws]
        pts = fuse_backproject(depths, w.poses, w.intrinsics, float(pairs_cfg["voxel_size_m"]),
                               int(pairs_cfg.get("fusion_pixel_stride", 2)))
    result = {"first": w.first, "scene": w.scene, "sequence": w.sequence, "n_points": int(len(pts))}
    if len(pts) == 0:
        return result | {"ok": False}
    # image files first, fragment second, sidecar last: the sidecar marks the window as finished
    for q in w.queries:
        for src, dst in ((w.frames[q].color_file, w.image_file_at(q)), (w.frames[q].depth_file, w.depth_file_at(q))):
            atomic_write_bytes(out / dst, Path(src).read_bytes())
    atomic_save_npy(out / w.cloud_file, pts.astype(np.float32))
    content = _content_hash(out / w.cloud_file)
    atomic_write_text(out / w.cloud_file.replace(".npy", ".pose.txt"), format_matrix(w.poses[0]))
    atomic_write_json(out / w.cloud_file.replace(".npy", ".json"), {"key": w.key, "n_points": int(len(pts)),
                      "frames": [f.index for f in w.frames], "sha256": content})
    return result | {"ok": True, "sha256": content}


def _content_hash(path: Path) -> str | None:
    """First 20 hex digits of a file's sha256 (None when it cannot be read)."""
    try:
        return file_sha256(path, 20)
    except OSError:
        return None


def _read_json_or_none(path: Path) -> dict | None:
    """A cache or sidecar file, or None when it is missing or damaged (the work is then redone)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


# ----------------------------------------------------------------------------------------------
# stage 3: overlaps


@lru_cache(maxsize=64)
def _fragment_index(path: str) -> FragmentIndex:
    return FragmentIndex(np.load(path))


def _overlap_task(args) -> list[float | None]:
    """Overlaps of one image with its candidate fragments (worker process)."""
    depth_path, intr, scale, max_d, stride, radius, threshold, candidates = args
    depth = depth_to_metres(read_depth_raw(depth_path), scale, max_d)
    pts, _ = backproject_depth(depth, intr, stride)
    return [_fragment_index(path).overlap(pts, np.asarray(t), radius, threshold) for path, t in candidates]


# ----------------------------------------------------------------------------------------------


@dataclass
class PrepareResult:
    out: Path
    summary: dict[str, Any]
    pairs: list[dict] = field(default_factory=list)


def _run(pool, fn: Callable, tasks: list, progress, label: str, on_result: Callable | None = None) -> list:
    """Results of ``fn`` over ``tasks`` in order; ``on_result(i, result)`` runs as each arrives (so
    finished work is saved before the stage ends, and an interrupted run keeps it)."""
    task_id = progress.add_task(label, total=len(tasks)) if progress else None
    results = []
    iterator = pool.map(fn, tasks, chunksize=max(1, len(tasks) // 64)) if pool else map(fn, tasks)
    for i, r in enumerate(iterator):
        results.append(r)
        if on_result is not None:
            on_result(i, r)
        if progress:
            progress.advance(task_id)
    return results


def _init_worker(parent: int):
    import cv2

    cv2.setNumThreads(1)
    _die_with_parent(parent)


def _die_with_parent(parent: int) -> None:
    """Worker processes end when prepare's main process (pid ``parent``) dies, even by SIGKILL (no
    orphans holding ~200 MB each): Linux's parent-death signal, else a thread watching the pid.
    ``parent`` comes from the main process: a worker still starting when it died sees init here."""
    import signal
    import threading

    if os.getppid() != parent:
        os._exit(1)
    try:
        import ctypes

        PR_SET_PDEATHSIG = 1
        if ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL) == 0:
            if os.getppid() != parent:  # the parent died before the call
                os._exit(1)
            return
    except (OSError, AttributeError):
        pass

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


@contextmanager
def output_lock(out: Path):
    """Exclusive lock on a prepare output folder: a second prepare into it fails at once instead of
    interleaving its files with the first's. Released when the holder exits or dies."""
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    fh = open(out / ".prepare.lock", "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        raise PrepareError(f"{out} is being written by another prepare ({holder}); wait for it or use "
                           "another --out") from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}")
    fh.flush()
    try:
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def _check_inputs(out: Path, raw: Path, protocol: Protocol) -> dict:
    """A folder holds one dataset: refuse to prepare into it from another raw root or card.
    Returns what ``inputs.json`` records (written once the raw root has been read)."""
    path = out / "inputs.json"
    want = {"raw_root": str(raw.resolve()), "protocol": protocol.name}
    have = _read_json_or_none(path)
    if have is not None and have != want:
        raise PrepareError(f"{out} was prepared from {have.get('raw_root')} with card {have.get('protocol')!r}; "
                           f"this run uses {want['raw_root']} with {want['protocol']!r}. Use another --out "
                           "(or delete the folder) so the two never mix.")
    return want


def prepare(
    raw: str | Path,
    out: str | Path,
    protocol: Protocol,
    workers: int = 2,
    export_matr_metadata: bool = False,
    show_progress: bool = True,
) -> PrepareResult:
    """Build fragments and pairs for every sequence of ``raw`` under ``protocol`` (see
    :func:`_prepare`), holding the output folder's lock."""
    raw, out = Path(raw), Path(out)
    with output_lock(out):
        inputs = _check_inputs(out, raw, protocol)
        return _prepare(raw, out, protocol, workers, export_matr_metadata, show_progress, inputs)


def _prepare(
    raw: Path,
    out: Path,
    protocol: Protocol,
    workers: int = 2,
    export_matr_metadata: bool = False,
    show_progress: bool = True,
    inputs: dict | None = None,
) -> PrepareResult:
    """Build fragments and pairs for every sequence of ``raw`` under ``protocol``.

    Args:
        raw: raw dataset root (the layout the card's ``dataset.format`` names).
        out: output folder; created, and reused for resuming when it exists.
        protocol: the protocol card.
        workers: worker processes (1 = run in this process).
        export_matr_metadata: also write ``metadata/{train,val,test}-full.pkl`` for the reference code.

    Returns:
        the output folder, the summary dict and the pair rows.

    Raises:
        DatasetLayoutError: missing root or wrong layout. PrepareError: no usable frame at all,
            the folder is locked by another prepare, or it was prepared from other inputs.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    raw, out = Path(raw), Path(out)
    pairs_cfg, dataset_cfg = protocol.pairs, protocol.dataset
    scale, max_d = float(dataset_cfg.get("depth_scale", 1000.0)), float(dataset_cfg.get("max_depth_m", 6.0))
    sequences, left_out = discover(raw, protocol)
    if inputs is not None and not (out / "inputs.json").is_file():
        atomic_write_json(out / "inputs.json", inputs)   # the raw root is readable: this folder is its
    out.mkdir(parents=True, exist_ok=True)
    (out / "cache").mkdir(exist_ok=True)

    # spawn, not fork: a forked child inherits OpenCV's / OpenBLAS' thread pools mid-state and can
    # hang (seen under pytest); scripts that call prepare(workers > 1) need the usual
    # `if __name__ == "__main__":` guard
    pool = (ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker,
                                initargs=(os.getpid(),)) if workers > 1 else None)
    progress = Progress(TextColumn("{task.description:<22}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), disable=not show_progress, transient=False)
    try:
        with progress:
            # -- stage 1: check every frame (cached per sequence by file signature)
            checks: dict[tuple[str, str], dict[int, dict]] = {}
            todo = []
            for seq in sequences:
                sig = hashlib.sha256(json.dumps([
                    _file_signature([f.color_file, f.depth_file, f.pose_file]) for f in seq.frames
                ] + [seq.intrinsics.matrix.tolist(), scale, max_d,
                     [f.pose.tolist() if f.pose is not None else f.pose_error for f in seq.frames]]
                ).encode()).hexdigest()[:20]
                cache_file = out / "cache" / f"frames__{seq.scene}__{seq.sequence}.json"
                cached = _read_json_or_none(cache_file)
                if cached and cached.get("signature") == sig:
                    checks[(seq.scene, seq.sequence)] = {int(k): v for k, v in cached["frames"].items()}
                else:
                    todo.append((seq, sig, cache_file))
            tasks = [(f, seq.intrinsics, scale, max_d) for seq, _, _ in todo for f in seq.frames]
            results = _run(pool, _check_frame_task, tasks, progress, "checking frames")
            pos = 0
            for seq, sig, cache_file in todo:
                res = {r["index"]: r for r in results[pos:pos + len(seq.frames)]}
                pos += len(seq.frames)
                checks[(seq.scene, seq.sequence)] = res
                atomic_write_json(cache_file, {"signature": sig, "frames": {str(k): v for k, v in res.items()}})
            timings["check_frames_s"] = time.perf_counter() - t_start

            skipped = [SkipRecord(s.scene, s.sequence, r["index"], r["reason"], r["file"], r.get("detail", ""))
                       for s in sequences for r in checks[(s.scene, s.sequence)].values()
                       if not r["ok"] and s.split_of_frame.get(r["index"]) is not None]
            n_found = sum(len(s.frames) for s in sequences)
            n_outside = sum(1 for s in sequences for f in s.frames if s.split_of_frame.get(f.index) is None)
            n_valid = sum(1 for s in sequences for r in checks[(s.scene, s.sequence)].values()
                          if r["ok"] and s.split_of_frame.get(r["index"]) is not None)
            if n_valid == 0:
                reasons = sorted({f"{k.reason}: {k.file}" + (f" ({k.detail})" if k.detail else "") for k in skipped})[:5]
                raise PrepareError(f"no usable frame under {raw} (first problems: {reasons})")

            # -- stage 2: windows and fusion
            windows: list[Window] = []
            dropped_frames = 0
            for seq in sequences:
                ws, dropped = build_windows(seq, checks[(seq.scene, seq.sequence)],
                                            int(pairs_cfg.get("fragment_frames", 25)),
                                            bool(pairs_cfg.get("drop_partial_window", True)), pairs_cfg)
                windows += ws
                dropped_frames += dropped
            t0 = time.perf_counter()
            fuse_todo = []
            for w in windows:
                w.key = _window_key(w, pairs_cfg, dataset_cfg)
                side = out / w.cloud_file.replace(".npy", ".json")
                done = _read_json_or_none(side)
                # reused only when its inputs (key) and its bytes (content hash) are what was written
                if done and done.get("key") == w.key and done.get("sha256") and \
                        _content_hash(out / w.cloud_file) == done["sha256"]:
                    w.ok, w.n_points, w.content = True, int(done["n_points"]), done["sha256"]
                else:
                    fuse_todo.append(w)
            fused = _run(pool, _fuse_task, [(w, str(out), pairs_cfg, dataset_cfg) for w in fuse_todo],
                         progress, "fusing fragments")
            for w, r in zip(fuse_todo, fused):
                w.ok, w.n_points, w.content = r["ok"], r["n_points"], r.get("sha256", "")
            timings["fuse_s"] = time.perf_counter() - t0
            empty = [{"scene": w.scene, "sequence": w.sequence, "first_frame": w.first,
                      "frames": [f.index for f in w.frames]} for w in windows if not w.ok]
            good = [w for w in windows if w.ok]
            for scene in sorted({w.scene for w in good}):
                intr = next(w.intrinsics for w in good if w.scene == scene)
                atomic_write_text(out / "data" / scene / "camera-intrinsics.txt", format_matrix(intr.matrix))

            # -- stage 3: overlaps of each image with the fragments of its segment
            t0 = time.perf_counter()
            radius = float(pairs_cfg.get("overlap_radius_m", 0.0375))
            stride = int(pairs_cfg.get("overlap_pixel_stride", 2))
            threshold = float(pairs_cfg.get("overlap_threshold", 0.5))
            own = bool(pairs_cfg.get("include_own_window", True))
            groups: dict[tuple, list[Window]] = {}
            for w in good:
                groups.setdefault((w.scene, w.sequence, w.split), []).append(w)
            ov_params = {"radius": radius, "stride": stride, "threshold": threshold, "own": own,
                         "scale": scale, "max_depth": max_d}
            candidates_of: list[tuple[Window, int, list[Window], Path, str]] = []
            ov_todo = []
            ov_results: dict[int, list] = {}
            for ws in groups.values():
                # windows that split a segment further (a skipped run of frames) stay one segment:
                # same sequence and split is what "the image's sequence" means here
                for img in ws:
                    cands = [c for c in ws if own or c is not img]
                    for q in img.queries:
                        frame = img.frames[q].index
                        # keyed by content: the fragments' bytes and the query depth's, not their names
                        key = hashlib.sha256(json.dumps(
                            [ov_params, img.key, [c.key for c in cands], [c.content for c in cands],
                             _content_hash(out / img.depth_file_at(q))] + ([q] if q else []),
                            sort_keys=True).encode()).hexdigest()[:20]
                        cache_file = out / "cache" / "overlaps" / f"{img.scene}__{img.sequence}__{frame:06d}.json"
                        candidates_of.append((img, q, cands, cache_file, key))
                        cached = _read_json_or_none(cache_file)
                        if cached and cached.get("key") == key:
                            ov_results[len(candidates_of) - 1] = cached["overlaps"]
                            continue
                        inv_img = invert_rigid(img.poses[q])
                        cand_args = [(str(out / c.cloud_file), (inv_img @ c.poses[0]).tolist()) for c in cands]
                        ov_todo.append((len(candidates_of) - 1, (str(out / img.depth_file_at(q)), img.intrinsics,
                                                                 scale, max_d, stride, radius, threshold, cand_args)))
            def keep_overlaps(j: int, res: list) -> None:   # cached as each image finishes
                i = ov_todo[j][0]
                ov_results[i] = res
                cache_file, key = candidates_of[i][3:]
                atomic_write_json(cache_file, {"key": key, "overlaps": res})

            _run(pool, _overlap_task, [t for _, t in ov_todo], progress, "measuring overlaps", keep_overlaps)
            timings["overlap_s"] = time.perf_counter() - t0
    finally:
        if pool:
            pool.shutdown()

    # -- stage 4: manifest, summary, metadata
    rows = []
    measured: list[float] = []
    culled = 0
    for i, (img, q, cands, _, _) in enumerate(candidates_of):
        inv_img = invert_rigid(img.poses[q])
        frame = img.frames[q].index
        for c, ov in zip(cands, ov_results[i]):
            if ov is None:
                culled += 1
                continue
            measured.append(ov)
            if ov < threshold:
                continue
            rows.append({
                "pair_id": f"{img.scene}-{img.sequence}-i{frame:06d}-c{c.first:06d}",
                "scene": img.scene, "sequence": img.sequence, "split": img.split,
                "image_frame": frame, "cloud_frame": c.first,
                "image_file": img.image_file_at(q), "depth_file": img.depth_file_at(q), "cloud_file": c.cloud_file,
                "overlap": round(float(ov), 6),
                "cloud_to_image": (inv_img @ c.poses[0]).tolist(),
                "intrinsics": img.intrinsics.matrix.tolist(),
                "image_size": [img.intrinsics.height, img.intrinsics.width],
                "num_points": c.n_points,
            })
    rows.sort(key=lambda r: r["pair_id"])
    atomic_write_text(out / "pairs.jsonl", "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    atomic_write_text(out / "protocol.toml", protocol.source_text)

    reasons: dict[str, int] = {}
    for s in skipped:
        reasons[s.reason] = reasons.get(s.reason, 0) + 1
    npts = [w.n_points for w in good]
    summary = {
        "protocol": {"name": protocol.name, "version": protocol.version,
                     "pairs_hash": protocol.section_hash("dataset", "split", "pairs")},
        "raw_root": str(raw),
        "frames": {"found": n_found, "outside_protocol": n_outside, "valid": n_valid,
                   "skipped": len(skipped), "skipped_by_reason": dict(sorted(reasons.items())),
                   "in_dropped_partial_windows": dropped_frames},
        "skipped_frames": [s.__dict__ for s in sorted(skipped, key=lambda s: (s.scene, s.sequence, s.index))],
        "sequences": [{"scene": s.scene, "sequence": s.sequence, "frames": len(s.frames),
                       "splits": sorted({v for v in s.split_of_frame.values() if v})} for s in sequences],
        "sequences_left_out": left_out,
        "warnings": _warnings(rows, good, dropped_frames, int(pairs_cfg.get("fragment_frames", 25))),
        "fragments": {"written": len(good), "empty_not_written": empty,
                      "points_min": min(npts) if npts else 0, "points_median": float(np.median(npts)) if npts else 0,
                      "points_max": max(npts) if npts else 0},
        "pairs": {s: sum(r["split"] == s for r in rows) for s in SPLITS} | {"total": len(rows)},
        "query_images": {s: sum(len(w.queries) for w in good if w.split == s) for s in SPLITS},
        "candidates": {"total": len(measured) + culled, "measured": len(measured),
                       "culled_below_threshold": culled, "threshold": threshold},
        "overlap_histogram": {"bin_edges": HIST_BINS,
                              "measured": np.histogram(measured, bins=HIST_BINS)[0].tolist(),
                              "kept": np.histogram([r["overlap"] for r in rows], bins=HIST_BINS)[0].tolist()},
    }
    atomic_write_json(out / "summary.json", summary)
    if export_matr_metadata:
        export_reference_metadata(out, rows)
    timings["total_s"] = time.perf_counter() - t_start
    timings["frames_per_s"] = n_found / timings["total_s"] if timings["total_s"] > 0 else 0.0
    atomic_write_json(out / "timings.json", timings)
    summary["timings"] = timings
    return PrepareResult(out, summary, rows)


def _warnings(rows: list[dict], good: list[Window], dropped_frames: int, window: int) -> list[str]:
    """What a user should hear about even though prepare succeeded (summary.json and the console)."""
    out = []
    if not good:
        out.append(f"no fragment was written: a window needs {window} consecutive valid frames of one split "
                   f"segment ({dropped_frames} valid frames were in shorter, dropped runs)")
    elif not rows:
        out.append("no image-fragment pair reached the overlap threshold: the benchmark is empty")
    for split in SPLITS:
        if good and any(w.split == split for w in good) and not any(r["split"] == split for r in rows):
            out.append(f"split {split!r} has fragments but no pairs")
    return out


def export_reference_metadata(out: Path, rows: list[dict]) -> list[Path]:
    """Write ``metadata/{train,val,test}-full.pkl`` as 2D3D-MATR's ``SevenScenes2D3DHardPairDataset`` reads them.

    Field names and path convention of the reference: paths relative to ``OUT/data``,
    ``cloud_to_image`` a (4, 4) float64 array, ``<scene>/camera-intrinsics.txt`` beside the data.
    """
    written = []
    for split in SPLITS:
        items = [{
            "scene_name": r["scene"],
            "image_file": r["image_file"].removeprefix("data/"),
            "depth_file": r["depth_file"].removeprefix("data/"),
            "cloud_file": r["cloud_file"].removeprefix("data/"),
            "overlap": float(r["overlap"]),
            "cloud_to_image": np.asarray(r["cloud_to_image"], dtype=np.float64),
        } for r in rows if r["split"] == split]
        path = out / "metadata" / f"{split}-full.pkl"
        atomic_write_bytes(path, pickle.dumps(items, protocol=4))
        written.append(path)
    return written
