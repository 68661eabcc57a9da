"""Microsoft 7-Scenes layout: ``<scene>/seq-XX/frame-XXXXXX.{color.png|color.jpg,depth.png,pose.txt}``.

Intrinsics come from ``camera-intrinsics.txt`` (scene folder, or the raw root) when present, else
from the protocol card (fx = fy = 585, cx = 320, cy = 240). Splits: a scene's ``TrainSplit.txt`` /
``TestSplit.txt`` when present, else the card's official table; ``[[split.frame_ranges]]`` entries
override single sequences frame by frame (the ``7scenes-mini`` card).
"""

from __future__ import annotations

import re
from pathlib import Path

from ..files import read_intrinsics_file
from ..protocol import Protocol
from ..types import FrameRef, Intrinsics, SequenceRef
from . import DatasetLayoutError
from .splits import read_split_file, sequence_split

_SEQ_DIR = re.compile(r"^seq-(\d+)$")
_FRAME = re.compile(r"^frame-(\d+)\.(color\.png|color\.jpg|depth\.png|pose\.txt)$")

LAYOUT_HINT = "<root>/<scene>/seq-XX/frame-XXXXXX.color.png (or .color.jpg), .depth.png, .pose.txt"


def default_intrinsics(protocol: Protocol) -> Intrinsics:
    return protocol.dataset.intrinsics.intrinsics


def find_intrinsics(candidates: list[Path], protocol: Protocol) -> Intrinsics:
    base = default_intrinsics(protocol)
    for path in candidates:
        if path.is_file():
            k = read_intrinsics_file(path)
            return Intrinsics.from_matrix(k, base.width, base.height)
    return base


def list_frames(seq_dir: Path, scene: str, sequence: str) -> list[FrameRef]:
    """All frame numbers found in one sequence folder, with whichever files exist for each."""
    files: dict[int, dict[str, Path]] = {}
    for path in seq_dir.iterdir():
        m = _FRAME.match(path.name)
        if m:
            files.setdefault(int(m.group(1)), {})[m.group(2)] = path
    frames = []
    for idx in sorted(files):
        f = files[idx]
        color = f.get("color.png") or f.get("color.jpg")
        frames.append(FrameRef(scene, sequence, idx, color, f.get("depth.png"), f.get("pose.txt")))
    return frames


def _scene_dirs(root: Path) -> list[Path]:
    """Scene folders under root; root itself when it directly holds seq-XX folders."""
    def has_seqs(d: Path) -> bool:
        return any(_SEQ_DIR.match(c.name) and c.is_dir() for c in d.iterdir())

    if has_seqs(root):
        return [root]
    return sorted(d for d in root.iterdir() if d.is_dir() and has_seqs(d))


def discover(root: Path, protocol: Protocol) -> tuple[list[SequenceRef], list[dict]]:
    split_cfg = protocol.split
    wanted = set(protocol.dataset.scenes)
    scenes = [d for d in _scene_dirs(root) if not wanted or d.name in wanted]
    if not scenes:
        names = f" (protocol scenes: {', '.join(sorted(wanted))})" if wanted else ""
        raise DatasetLayoutError(f"no 7-Scenes scene folder found under {root}{names}; expected {LAYOUT_HINT}")
    val_rule = split_cfg.val_rule
    sequences: list[SequenceRef] = []
    notes: list[dict] = []
    for scene_dir in scenes:
        scene = scene_dir.name
        train_file, test_file = scene_dir / "TrainSplit.txt", scene_dir / "TestSplit.txt"
        if train_file.is_file() or test_file.is_file():
            train = read_split_file(train_file) if train_file.is_file() else []
            test = read_split_file(test_file) if test_file.is_file() else []
            split_source = "split files"
        else:
            train = list(dict(split_cfg.train).get(scene, []))
            test = list(dict(split_cfg.test).get(scene, []))
            split_source = "protocol table"
        intr = find_intrinsics([scene_dir / "camera-intrinsics.txt", root / "camera-intrinsics.txt"], protocol)
        seen: dict[int, Path] = {}
        for seq_dir in sorted(d for d in scene_dir.iterdir() if d.is_dir() and _SEQ_DIR.match(d.name)):
            number = int(_SEQ_DIR.match(seq_dir.name).group(1))
            sequence = f"seq-{number:02d}"
            if number in seen:  # seq-1 beside seq-01: one sequence number, two folders; keep the first
                notes.append({"scene": scene, "sequence": sequence, "folder": str(seq_dir),
                              "reason": f"same sequence number as {seen[number]}; left out"})
                continue
            seen[number] = seq_dir
            frames = list_frames(seq_dir, scene, sequence)
            if not frames:
                notes.append({"scene": scene, "sequence": sequence, "reason": "no frame files", "folder": str(seq_dir)})
                continue
            seq_intr = find_intrinsics([seq_dir / "camera-intrinsics.txt"], protocol) if (
                seq_dir / "camera-intrinsics.txt").is_file() else intr
            rng = split_cfg.frame_range(scene, number)
            if rng is not None:
                split_of = {f.index: rng.split_of(f.index) for f in frames}
            else:
                s = sequence_split(number, train, test, val_rule)
                if s is None:
                    notes.append({"scene": scene, "sequence": sequence, "folder": str(seq_dir),
                                  "reason": f"sequence in no split ({split_source})"})
                    continue
                split_of = {f.index: s for f in frames}
            sequences.append(SequenceRef(scene, sequence, frames, seq_intr, split_of))
    if not sequences:
        raise DatasetLayoutError(f"no usable sequence under {root}: {notes}")
    return sequences, notes
