"""Builders of tiny raw datasets in temp folders, from the shared format fixture."""

from __future__ import annotations

import shutil
from pathlib import Path

FIXTURE_FRAMES = (150, 160, 163, 170)


def copy_frame(src_seq: Path, src_index: int, dst_seq: Path, dst_index: int) -> None:
    dst_seq.mkdir(parents=True, exist_ok=True)
    for suffix in ("color.png", "depth.png", "pose.txt"):
        shutil.copyfile(src_seq / f"frame-{src_index:06d}.{suffix}", dst_seq / f"frame-{dst_index:06d}.{suffix}")


def fixture_sequence(fixture: Path, dst_seq: Path, indices) -> None:
    """Write frames ``indices`` into ``dst_seq``, cycling through the fixture's four frames."""
    src = fixture / "redkitchen" / "seq-01"
    for k, idx in enumerate(indices):
        copy_frame(src, FIXTURE_FRAMES[k % 4], dst_seq, idx)
