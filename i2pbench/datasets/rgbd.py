"""Generic RGB-D sequences (the ``rgbd`` card): any scene and sequence names, splits from the card.

Layout (the 7-Scenes / 3DMatch-RGB-D one, with free names)::

    <root>/<scene>/<sequence>/frame-XXXXXX.color.png (or .color.jpg), frame-XXXXXX.depth.png,
                              frame-XXXXXX.pose.txt (4x4 camera-to-world)
    camera-intrinsics.txt     (3x3) in the sequence, the scene or the root folder; else the card's

A sequence folder is any sub-folder of a scene holding ``frame-*.depth.png`` files. Names must be
plain file names (letters, digits, ``.``, ``_``, ``-``): they become pair ids and output paths.
Depth units are the card's ``dataset.depth_scale`` (raw units per metre) and ``max_depth_m``.

Splits (``[split]`` of the card):

- ``rule = "lists"``: ``train``, ``val``, ``test`` are lists of ``"scene/sequence"`` or ``"scene"``
  (all its sequences); a sequence in no list is left out and listed in the summary;
- ``rule = "share"``: sequences sorted by name, shuffled with ``seed``; the first
  ``round(test_share * n)`` are test, the next ``round(val_share * n)`` val, the rest train.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..protocol import Protocol
from ..protocol_spec import SplitSpec
from ..types import SequenceRef
from . import DatasetLayoutError
from .sevenscenes import find_intrinsics, list_frames

SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
LAYOUT_HINT = "<root>/<scene>/<sequence>/frame-XXXXXX.color.png (or .color.jpg), .depth.png, .pose.txt"


def _is_sequence(d: Path) -> bool:
    return d.is_dir() and any(d.glob("frame-*.depth.png"))


def _assign_splits(names: list[str], split_cfg: SplitSpec) -> dict[str, str | None]:
    """``scene/sequence`` -> split (or None) under the card's rule (``lists`` or ``share``; the
    card parser has checked the rule, the shares and the list types)."""
    if split_cfg.rule == "share":
        order = sorted(names)
        np.random.default_rng(split_cfg.seed).shuffle(order)
        n_test, n_val = round(split_cfg.test_share * len(order)), round(split_cfg.val_share * len(order))
        return {name: "test" if i < n_test else "val" if i < n_test + n_val else "train"
                for i, name in enumerate(order)}
    out: dict[str, str | None] = {name: None for name in names}
    for split in ("train", "val", "test"):
        for entry in getattr(split_cfg, split):
            hits = [n for n in names if n == entry or n.split("/")[0] == entry]
            if not hits:
                raise ValueError(f"[split] {split} names {entry!r}, which is no scene or scene/sequence on disk "
                                 f"(found: {', '.join(sorted(names)[:8])})")
            for n in hits:
                if out[n] not in (None, split):
                    raise ValueError(f"[split] {n!r} is listed in both {out[n]} and {split}")
                out[n] = split
    return out


def discover(root: Path, protocol: Protocol) -> tuple[list[SequenceRef], list[dict]]:
    wanted = set(protocol.dataset.scenes)
    scene_dirs = [d for d in sorted(root.iterdir()) if d.is_dir() and any(_is_sequence(c) for c in d.iterdir())
                  and (not wanted or d.name in wanted)]
    if not scene_dirs:
        raise DatasetLayoutError(f"no scene folder with sequences under {root}; expected {LAYOUT_HINT}")
    notes: list[dict] = []
    found: list[tuple[Path, Path]] = []
    for scene_dir in scene_dirs:
        for seq_dir in sorted(c for c in scene_dir.iterdir() if _is_sequence(c)):
            if not (SAFE_NAME.match(scene_dir.name) and SAFE_NAME.match(seq_dir.name)):
                notes.append({"scene": scene_dir.name, "sequence": seq_dir.name, "folder": str(seq_dir),
                              "reason": "name is not a plain file name (letters, digits, '.', '_', '-')"})
                continue
            found.append((scene_dir, seq_dir))
    splits = _assign_splits([f"{s.name}/{q.name}" for s, q in found], protocol.split)
    sequences: list[SequenceRef] = []
    for scene_dir, seq_dir in found:
        scene, sequence = scene_dir.name, seq_dir.name
        split = splits[f"{scene}/{sequence}"]
        if split is None:
            notes.append({"scene": scene, "sequence": sequence, "folder": str(seq_dir),
                          "reason": "sequence in no split (card [split] lists)"})
            continue
        intr = find_intrinsics([seq_dir / "camera-intrinsics.txt", scene_dir / "camera-intrinsics.txt",
                                root / "camera-intrinsics.txt"], protocol)
        frames = list_frames(seq_dir, scene, sequence)
        sequences.append(SequenceRef(scene, sequence, frames, intr, {f.index: split for f in frames}))
    if not sequences:
        raise DatasetLayoutError(f"no usable sequence under {root}: {notes}")
    return sequences, notes
