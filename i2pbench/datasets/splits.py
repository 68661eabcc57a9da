"""Split assignment rules shared by the adapters (sequence tables, split files); frame-range
overrides are :class:`i2pbench.protocol_spec.FrameRange`."""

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
