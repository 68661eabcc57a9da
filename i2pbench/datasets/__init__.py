"""Raw dataset adapters: one module per on-disk format, each knowing only its own layout.

An adapter turns a raw root folder and a protocol card into :class:`~i2pbench.types.SequenceRef`
objects (frames + intrinsics + split of each frame). Everything after that (fusion, pairing) is
format-independent and lives in :mod:`i2pbench.prepare`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from ..protocol import Protocol
from ..types import SequenceRef


class DatasetLayoutError(Exception):
    """The raw root is missing or does not look like the expected layout."""


def discover(raw_root: str | Path, protocol: Protocol) -> tuple[list[SequenceRef], list[dict]]:
    """Find the sequences of ``raw_root`` in the format named by ``protocol.dataset.format``.

    Returns:
        sequences: the sequences with split assignments.
        notes: dicts describing sequences found on disk but left out (no split), for the summary.
    """
    fmt = protocol.dataset.format
    adapters: dict[str, Callable] = {}
    from . import rgbd, rgbdv2, sevenscenes

    adapters["7scenes"] = sevenscenes.discover
    adapters["rgbdv2"] = rgbdv2.discover
    adapters["rgbd"] = rgbd.discover   # generic sequences, splits from the card
    if fmt not in adapters:
        raise ValueError(f"protocol {protocol.name}: unknown dataset format {fmt!r} (known: {sorted(adapters)})")
    root = Path(raw_root)
    if not root.exists():
        raise DatasetLayoutError(f"raw dataset root {root} does not exist")
    if not root.is_dir():
        raise DatasetLayoutError(f"raw dataset root {root} is not a folder")
    return adapters[fmt](root, protocol)
