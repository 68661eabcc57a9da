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

from .console import progress_bar
from .datasets import discover
from .files import (
    FrameError,
    atomic_save_npy,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    depth_to_metres,
    file_sha256,
    format_matrix,
    read_color,
    read_depth_raw,
    read_pose,
)
from .geometry import backproject_depth, invert_rigid
from .overlap import FragmentIndex
from .protocol import Protocol
from .protocol_spec import DatasetSpec, PairRule
from .types import FrameRef, Intrinsics, SequenceRef, SkipRecord

SPLITS = ("train", "val", "test")
HIST_BINS = [round(0.1 * i, 1) for i in range(11)]


class PrepareError(Exception):
    """Prepare cannot produce any usable output (the message says why)."""


# ----------------------------------------------------------------------------------------------
# the one cache helper: records keyed by a hash of everything they were computed from


def content_key(payload: Any) -> str:
    """First 20 hex digits of the sha256 of ``payload``'s canonical JSON (a cache or resume key)."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20]


def _read_json_or_none(path: Path) -> dict | None:
    """A cache or sidecar file, or None when it is missing or damaged (the work is then redone)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def read_record(path: Path, key: str, field: str = "key") -> dict | None:
    """The record at ``path`` when it was written for ``key`` (under ``field``); None when it is
    missing, damaged or stale, so the work it stands for is redone."""
    rec = _read_json_or_none(path)
    return rec if rec is not None and rec.get(field) == key else None


def write_record(path: Path, key: str, payload: dict, field: str = "key") -> None:
    """Store ``payload`` under ``key`` atomically (a killed run leaves the old record or none)."""
    atomic_write_json(path, {field: key, **payload})


def _content_hash(path: Path) -> str | None:
    """First 20 hex digits of a file's sha256 (None when it cannot be read)."""
    try:
        return file_sha256(path, 20)
    except OSError:
        return None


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


# ----------------------------------------------------------------------------------------------
# worker pool


class Workers:
    """A process pool (or this process, for ``workers = 1``) and the progress bar of the stages.

    Tasks are module-level functions of one job object, so they pickle to ``spawn`` workers."""

    def __init__(self, workers: int, show_progress: bool):
        # spawn, not fork: a forked child inherits OpenCV's / OpenBLAS' thread pools mid-state and can
        # hang (seen under pytest); scripts that call prepare(workers > 1) need the usual
        # `if __name__ == "__main__":` guard
        self.pool = (ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker,
                                         initargs=(os.getpid(),)) if workers > 1 else None)
        self.progress = progress_bar(show_progress)

    def __enter__(self) -> "Workers":
        self.progress.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.progress.__exit__(*exc)
        if self.pool:
            self.pool.shutdown()

    def run(self, label: str, fn: Callable, jobs: list, on_result: Callable | None = None) -> list:
        """Results of ``fn`` over ``jobs`` in order; ``on_result(i, result)`` runs as each arrives (so
        finished work is saved before the stage ends, and an interrupted run keeps it)."""
        task_id = self.progress.add_task(label, total=len(jobs))
        results = []
        iterator = self.pool.map(fn, jobs, chunksize=max(1, len(jobs) // 64)) if self.pool else map(fn, jobs)
        for i, r in enumerate(iterator):
            results.append(r)
            if on_result is not None:
                on_result(i, r)
            self.progress.advance(task_id)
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


# ----------------------------------------------------------------------------------------------
# stage 1: frame checks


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


@dataclass(frozen=True)
class CheckJob:
    """One frame to read and check (see :func:`check_frame`)."""

    frame: FrameRef
    intrinsics: Intrinsics
    depth_scale: float
    max_depth_m: float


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


def _check_frame_task(job: CheckJob) -> dict:
    return check_frame(job.frame, job.intrinsics, job.depth_scale, job.max_depth_m)


FrameChecks = dict[tuple[str, str], dict[int, dict]]   # (scene, sequence) -> frame index -> check_frame result


def check_frames(sequences: list[SequenceRef], ds: DatasetSpec, cache: Path, workers: Workers) -> FrameChecks:
    """Stage 1: every frame read and checked once; cached per sequence under its files' signatures."""
    checks: FrameChecks = {}
    todo = []
    for seq in sequences:
        sig = content_key([_file_signature([f.color_file, f.depth_file, f.pose_file]) for f in seq.frames]
                          + [seq.intrinsics.matrix.tolist(), ds.depth_scale, ds.max_depth_m,
                             [f.pose.tolist() if f.pose is not None else f.pose_error for f in seq.frames]])
        cache_file = cache / f"frames__{seq.scene}__{seq.sequence}.json"
        cached = read_record(cache_file, sig, field="signature")
        if cached:
            checks[(seq.scene, seq.sequence)] = {int(k): v for k, v in cached["frames"].items()}
        else:
            todo.append((seq, sig, cache_file))
    jobs = [CheckJob(f, seq.intrinsics, ds.depth_scale, ds.max_depth_m) for seq, _, _ in todo for f in seq.frames]
    results = workers.run("checking frames", _check_frame_task, jobs)
    pos = 0
    for seq, sig, cache_file in todo:
        res = {r["index"]: r for r in results[pos:pos + len(seq.frames)]}
        pos += len(seq.frames)
        checks[(seq.scene, seq.sequence)] = res
        write_record(cache_file, sig, {"frames": {str(k): v for k, v in res.items()}}, field="signature")
    return checks


@dataclass
class FrameCounts:
    found: int
    outside_protocol: int
    valid: int
    skipped: list[SkipRecord]


def count_frames(sequences: list[SequenceRef], checks: FrameChecks, raw: Path) -> FrameCounts:
    """Frames found, outside every split, valid and skipped (with reasons); PrepareError when none is valid."""
    in_split = lambda s, i: s.split_of_frame.get(i) is not None  # noqa: E731
    skipped = [SkipRecord(s.scene, s.sequence, r["index"], r["reason"], r["file"], r.get("detail", ""))
               for s in sequences for r in checks[(s.scene, s.sequence)].values()
               if not r["ok"] and in_split(s, r["index"])]
    counts = FrameCounts(
        found=sum(len(s.frames) for s in sequences),
        outside_protocol=sum(1 for s in sequences for f in s.frames if not in_split(s, f.index)),
        valid=sum(1 for s in sequences for r in checks[(s.scene, s.sequence)].values() if r["ok"] and in_split(s, r["index"])),
        skipped=skipped)
    if counts.valid == 0:
        reasons = sorted({f"{k.reason}: {k.file}" + (f" ({k.detail})" if k.detail else "") for k in skipped})[:5]
        raise PrepareError(f"no usable frame under {raw} (first problems: {reasons})")
    return counts


# ----------------------------------------------------------------------------------------------
# stage 2: index (windows) and fusion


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

    @property
    def sidecar_file(self) -> str:
        """The fragment's resume record (its key, size, frames and content hash)."""
        return self.cloud_file.replace(".npy", ".json")

    def image_file_at(self, pos: int) -> str:
        ext = Path(self.frames[pos].color_file).suffix
        return f"{self.rel_dir}/color_{self.frames[pos].index:06d}{ext}"

    def depth_file_at(self, pos: int) -> str:
        return f"{self.rel_dir}/depth_{self.frames[pos].index:06d}.png"


def query_positions(split: str, n_frames: int, rule: PairRule) -> list[int]:
    """Positions in a window of its query images.

    The reference uses the first frame of each window (``image_frame = "first"``, the only value
    the card accepts). For training splits only, ``train_query_stride = k`` (k > 0) makes frames 0,
    k, 2k, ... of the window query images too, each paired with the fragments of its segment by
    the same overlap rule; val and test keep the first frame, so their pairs (and numbers) stay the
    reference's.
    """
    if split != "train" or rule.train_query_stride == 0:
        return [0]
    return list(range(0, n_frames, rule.train_query_stride))


def build_windows(seq: SequenceRef, checks: dict[int, dict], rule: PairRule) -> tuple[list[Window], int]:
    """Cut a sequence into windows of ``rule.fragment_frames`` consecutive valid frames that never
    cross a split boundary.

    Returns:
        windows, and the number of valid frames left in dropped partial windows.
    """
    windows: list[Window] = []
    dropped = 0
    segment: list[FrameRef] = []
    segment_split: str | None = None

    def flush():
        nonlocal dropped
        for start in range(0, len(segment), rule.fragment_frames):
            chunk = segment[start:start + rule.fragment_frames]
            if len(chunk) < rule.fragment_frames and rule.drop_partial_window:
                dropped += len(chunk)
                continue
            poses = [np.asarray(checks[f.index]["pose"]) for f in chunk]
            windows.append(Window(seq.scene, seq.sequence, segment_split, chunk, poses, seq.intrinsics,
                                  query_positions(segment_split, len(chunk), rule)))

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


def window_key(w: Window, rule: PairRule, ds: DatasetSpec) -> str:
    """What a fragment depends on: its frames' files and poses, the camera, fusion and depth units."""
    payload = {
        "frames": [[f.index, _file_signature([f.depth_file, f.color_file, f.pose_file])] for f in w.frames],
        "poses": [p.tolist() for p in w.poses],
        "intrinsics": w.intrinsics.matrix.tolist(),
        "fusion": rule.fusion_key,
        "depth": {"depth_scale": ds.depth_scale, "max_depth_m": ds.max_depth_m},
    }
    if w.queries != [0]:  # only then: folders prepared before the option keep their keys
        payload["queries"] = w.queries
    return content_key(payload)


@dataclass(frozen=True)
class FuseJob:
    """One window to fuse and write (see :func:`_fuse_task`)."""

    window: Window
    out: str
    rule: PairRule
    dataset: DatasetSpec


def _fuse_task(job: FuseJob) -> dict:
    """Fuse one window and write its fragment, pose and image files (worker process)."""
    from .fragments import fuse_backproject, fuse_tsdf

    w, out, rule, ds = job.window, Path(job.out), job.rule, job.dataset
    raws = [read_depth_raw(f.depth_file) for f in w.frames]
    if rule.fusion == "tsdf":
        pts = fuse_tsdf(raws, w.poses, w.intrinsics, rule.voxel_size_m, rule.tsdf_voxel_m, ds.depth_scale,
                        ds.max_depth_m)
    else:
        depths = [depth_to_metres(r, ds.depth_scale, ds.max_depth_m) for r in raws]
        pts = fuse_backproject(depths, w.poses, w.intrinsics, rule.voxel_size_m, rule.fusion_pixel_stride)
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
    write_record(out / w.sidecar_file, w.key, {"n_points": int(len(pts)), "frames": [f.index for f in w.frames],
                                              "sha256": content})
    return result | {"ok": True, "sha256": content}


def fuse_windows(windows: list[Window], out: Path, rule: PairRule, ds: DatasetSpec, workers: Workers) -> None:
    """Stage 2: fuse every window whose fragment is not already on disk as its key says (sets
    ``key``, ``ok``, ``n_points``, ``content`` of each window)."""
    todo = []
    for w in windows:
        w.key = window_key(w, rule, ds)
        done = read_record(out / w.sidecar_file, w.key)
        # reused only when its inputs (key) and its bytes (content hash) are what was written
        if done and done.get("sha256") and _content_hash(out / w.cloud_file) == done["sha256"]:
            w.ok, w.n_points, w.content = True, int(done["n_points"]), done["sha256"]
        else:
            todo.append(w)
    fused = workers.run("fusing fragments", _fuse_task, [FuseJob(w, str(out), rule, ds) for w in todo])
    for w, r in zip(todo, fused):
        w.ok, w.n_points, w.content = r["ok"], r["n_points"], r.get("sha256", "")


# ----------------------------------------------------------------------------------------------
# stage 3: overlaps


@lru_cache(maxsize=64)
def _fragment_index(path: str) -> FragmentIndex:
    return FragmentIndex(np.load(path))


@dataclass(frozen=True)
class OverlapJob:
    """The overlaps of one query image with its candidate fragments (see :func:`_overlap_task`).

    Attributes:
        depth_file: the query's depth image as written in the output folder.
        candidates: (fragment file, (4, 4) cam_from_fragment as nested lists) per candidate.
    """

    depth_file: str
    intrinsics: Intrinsics
    depth_scale: float
    max_depth_m: float
    pixel_stride: int
    radius_m: float
    threshold: float
    candidates: tuple


def _overlap_task(job: OverlapJob) -> list[float | None]:
    """Overlaps of one image with its candidate fragments (worker process); None = culled below
    the threshold without an exact measurement."""
    depth = depth_to_metres(read_depth_raw(job.depth_file), job.depth_scale, job.max_depth_m)
    pts, _ = backproject_depth(depth, job.intrinsics, job.pixel_stride)
    return [_fragment_index(path).overlap(pts, np.asarray(t), job.radius_m, job.threshold)
            for path, t in job.candidates]


@dataclass
class Query:
    """One query image (position ``q`` of window ``image``) and its candidate fragments."""

    image: Window
    q: int
    candidates: list[Window]
    cache_file: Path
    key: str
    overlaps: list | None = None


def candidate_groups(good: list[Window], rule: PairRule) -> list[list[Window]]:
    """Windows whose fragments may pair with each other's images: one sequence and split (the
    reference), or with ``same_sequence_only = false`` every sequence of a scene and split (their
    poses must share a world frame, as 7-Scenes' sequences of one scene do)."""
    groups: dict[tuple, list[Window]] = {}
    for w in good:
        # windows that split a segment further (a skipped run of frames) stay one group: same
        # sequence and split is what "the image's sequence" means here
        key = (w.scene, w.sequence, w.split) if rule.same_sequence_only else (w.scene, w.split)
        groups.setdefault(key, []).append(w)
    return list(groups.values())


def measure_overlaps(good: list[Window], out: Path, rule: PairRule, ds: DatasetSpec, workers: Workers) -> list[Query]:
    """Stage 3: the overlap of every query image with each candidate fragment, cached per image
    (keyed by the fragments' and the depth image's content) as each image finishes."""
    params = {"radius": rule.overlap_radius_m, "stride": rule.overlap_pixel_stride,
              "threshold": rule.overlap_threshold, "own": rule.include_own_window,
              "scale": ds.depth_scale, "max_depth": ds.max_depth_m}
    queries: list[Query] = []
    todo: list[tuple[Query, OverlapJob]] = []
    for ws in candidate_groups(good, rule):
        for img in ws:
            cands = [c for c in ws if rule.include_own_window or c is not img]
            for q in img.queries:
                frame = img.frames[q].index
                key = content_key([params, img.key, [c.key for c in cands], [c.content for c in cands],
                                   _content_hash(out / img.depth_file_at(q))] + ([q] if q else []))
                query = Query(img, q, cands, out / "cache" / "overlaps" / f"{img.scene}__{img.sequence}__{frame:06d}.json",
                              key)
                queries.append(query)
                cached = read_record(query.cache_file, key)
                if cached:
                    query.overlaps = cached["overlaps"]
                    continue
                inv_img = invert_rigid(img.poses[q])
                todo.append((query, OverlapJob(
                    str(out / img.depth_file_at(q)), img.intrinsics, ds.depth_scale, ds.max_depth_m,
                    rule.overlap_pixel_stride, rule.overlap_radius_m, rule.overlap_threshold,
                    tuple((str(out / c.cloud_file), (inv_img @ c.poses[0]).tolist()) for c in cands))))

    def keep(j: int, overlaps: list) -> None:   # cached as each image finishes
        query = todo[j][0]
        query.overlaps = overlaps
        write_record(query.cache_file, query.key, {"overlaps": overlaps})

    workers.run("measuring overlaps", _overlap_task, [job for _, job in todo], keep)
    return queries


# ----------------------------------------------------------------------------------------------
# stage 4: select pairs


@dataclass
class Selection:
    rows: list[dict]
    measured: list[float]     # every exactly measured overlap (the histogram)
    culled: int               # candidates culled below the threshold without a measurement


def pair_id(img: Window, frame: int, cloud: Window) -> str:
    """``scene-seq-iIMAGE-cCLOUD``; a fragment of another sequence (``same_sequence_only = false``)
    adds its sequence: ``scene-seq-iIMAGE-seqB-cCLOUD``."""
    other = f"{cloud.sequence}-" if cloud.sequence != img.sequence else ""
    return f"{img.scene}-{img.sequence}-i{frame:06d}-{other}c{cloud.first:06d}"


def select_pairs(queries: list[Query], rule: PairRule) -> Selection:
    """Stage 4: the image-fragment pairs at or above the overlap threshold, as manifest rows
    sorted by pair id."""
    rows, measured, culled = [], [], 0
    for query in queries:
        img, q = query.image, query.q
        inv_img = invert_rigid(img.poses[q])
        frame = img.frames[q].index
        for c, ov in zip(query.candidates, query.overlaps):
            if ov is None:
                culled += 1
                continue
            measured.append(ov)
            if ov < rule.overlap_threshold:
                continue
            rows.append({
                "pair_id": pair_id(img, frame, c),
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
    return Selection(rows, measured, culled)


# ----------------------------------------------------------------------------------------------
# stage 5: write


@dataclass
class PrepareResult:
    out: Path
    summary: dict[str, Any]
    pairs: list[dict] = field(default_factory=list)


def summarise(protocol: Protocol, raw: Path, sequences: list[SequenceRef], left_out: list[dict],
              counts: FrameCounts, windows: list[Window], dropped_frames: int, sel: Selection) -> dict:
    """The content of ``summary.json``: what was read, skipped, fused and paired."""
    good = [w for w in windows if w.ok]
    reasons: dict[str, int] = {}
    for s in counts.skipped:
        reasons[s.reason] = reasons.get(s.reason, 0) + 1
    npts = [w.n_points for w in good]
    rows = sel.rows
    return {
        "protocol": {"name": protocol.name, "version": protocol.version,
                     "pairs_hash": protocol.section_hash("dataset", "split", "pairs")},
        "raw_root": str(raw),
        "frames": {"found": counts.found, "outside_protocol": counts.outside_protocol, "valid": counts.valid,
                   "skipped": len(counts.skipped), "skipped_by_reason": dict(sorted(reasons.items())),
                   "in_dropped_partial_windows": dropped_frames},
        "skipped_frames": [s.__dict__ for s in sorted(counts.skipped, key=lambda s: (s.scene, s.sequence, s.index))],
        "sequences": [{"scene": s.scene, "sequence": s.sequence, "frames": len(s.frames),
                       "splits": sorted({v for v in s.split_of_frame.values() if v})} for s in sequences],
        "sequences_left_out": left_out,
        "warnings": _warnings(rows, good, dropped_frames, protocol.pairs.fragment_frames),
        "fragments": {"written": len(good),
                      "empty_not_written": [{"scene": w.scene, "sequence": w.sequence, "first_frame": w.first,
                                             "frames": [f.index for f in w.frames]} for w in windows if not w.ok],
                      "points_min": min(npts) if npts else 0, "points_median": float(np.median(npts)) if npts else 0,
                      "points_max": max(npts) if npts else 0},
        "pairs": {s: sum(r["split"] == s for r in rows) for s in SPLITS} | {"total": len(rows)},
        "query_images": {s: sum(len(w.queries) for w in good if w.split == s) for s in SPLITS},
        "candidates": {"total": len(sel.measured) + sel.culled, "measured": len(sel.measured),
                       "culled_below_threshold": sel.culled, "threshold": protocol.pairs.overlap_threshold},
        "overlap_histogram": {"bin_edges": HIST_BINS,
                              "measured": np.histogram(sel.measured, bins=HIST_BINS)[0].tolist(),
                              "kept": np.histogram([r["overlap"] for r in rows], bins=HIST_BINS)[0].tolist()},
    }


# ----------------------------------------------------------------------------------------------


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
    """Build fragments and pairs for every sequence of ``raw`` under ``protocol``.

    Stages: check frames, index (cut windows) and fuse, measure overlaps, select pairs, write; each
    expensive stage caches its results (:func:`read_record`), so a killed run resumes.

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
    raw, out = Path(raw), Path(out)
    with output_lock(out):
        inputs = _check_inputs(out, raw, protocol)
        return _prepare(raw, out, protocol, workers, export_matr_metadata, show_progress, inputs)


def _prepare(raw: Path, out: Path, protocol: Protocol, workers: int, export_matr_metadata: bool,
             show_progress: bool, inputs: dict) -> PrepareResult:
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    rule, ds = protocol.pairs, protocol.dataset
    sequences, left_out = discover(raw, protocol)
    if not (out / "inputs.json").is_file():
        atomic_write_json(out / "inputs.json", inputs)   # the raw root is readable: this folder is its
    (out / "cache").mkdir(parents=True, exist_ok=True)

    with Workers(workers, show_progress) as pool:
        checks = check_frames(sequences, ds, out / "cache", pool)
        timings["check_frames_s"] = time.perf_counter() - t_start
        counts = count_frames(sequences, checks, raw)

        t0 = time.perf_counter()
        windows: list[Window] = []
        dropped_frames = 0
        for seq in sequences:
            ws, dropped = build_windows(seq, checks[(seq.scene, seq.sequence)], rule)
            windows += ws
            dropped_frames += dropped
        fuse_windows(windows, out, rule, ds, pool)
        timings["fuse_s"] = time.perf_counter() - t0
        good = [w for w in windows if w.ok]
        for scene in sorted({w.scene for w in good}):
            intr = next(w.intrinsics for w in good if w.scene == scene)
            atomic_write_text(out / "data" / scene / "camera-intrinsics.txt", format_matrix(intr.matrix))

        t0 = time.perf_counter()
        queries = measure_overlaps(good, out, rule, ds, pool)
        timings["overlap_s"] = time.perf_counter() - t0

    sel = select_pairs(queries, rule)
    atomic_write_text(out / "pairs.jsonl", "".join(json.dumps(r, sort_keys=True) + "\n" for r in sel.rows))
    atomic_write_text(out / "protocol.toml", protocol.source_text)
    summary = summarise(protocol, raw, sequences, left_out, counts, windows, dropped_frames, sel)
    atomic_write_json(out / "summary.json", summary)
    if export_matr_metadata:
        export_reference_metadata(out, sel.rows)
    timings["total_s"] = time.perf_counter() - t_start
    timings["frames_per_s"] = counts.found / timings["total_s"] if timings["total_s"] > 0 else 0.0
    atomic_write_json(out / "timings.json", timings)
    summary["timings"] = timings
    return PrepareResult(out, summary, sel.rows)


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
