"""Split assignment rules shared by the adapters (sequence tables, split files, frame ranges)."""

from __future__ import annotations

import re
from pathlib import Path

_SEQ_RE = re.compile(r"(\d+)")


def read_split_file(path: Path) -> list[int]:
    """Parse a 7-Scenes ``TrainSplit.txt`` / ``TestSplit.txt`` (lines like ``sequence1``)."""
    numbers = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        m = _SEQ_RE.search(line)
        if m is None:
            raise ValueError(f"{path}: cannot read a sequence number from line {line!r}")
        numbers.append(int(m.group(1)))
    return numbers


def sequence_split(
    seq_number: int, train: list[int], test: list[int], val_rule: str
) -> str | None:
    """Split of one sequence from its scene's train/test lists and the validation carve-out rule.

    ``val_rule = "last-train-sequence"``: the highest-numbered train sequence of a scene with at
    least two train sequences is ``val``. ``"none"``: no validation split.
    """
    if seq_number in test:
        return "test"
    if seq_number in train:
        if val_rule == "last-train-sequence" and len(train) >= 2 and seq_number == max(train):
            return "val"
        if val_rule not in ("last-train-sequence", "none"):
            raise ValueError(f"unknown val_rule {val_rule!r}")
        return "train"
    return None


def frame_range_split(frame_index: int, rng: dict) -> str | None:
    """Split of a frame under a ``[[split.frame_ranges]]`` entry (inclusive ranges)."""
    for split in ("train", "val", "test"):
        if split in rng:
            lo, hi = rng[split]
            if lo <= frame_index <= hi:
                return split
    return None


def find_frame_range(split_cfg: dict, scene: str, seq_number: int) -> dict | None:
    for rng in split_cfg.get("frame_ranges", []):
        if rng.get("scene") == scene and int(rng.get("sequence", -1)) == seq_number:
            return rng
    return None
