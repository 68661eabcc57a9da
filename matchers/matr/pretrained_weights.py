"""Reading a third-party weight file we ship no copy of: the bytes are checked against the
sha256 recorded in our code, then loaded weights-only (never unpickled), from the same bytes."""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import torch


def load_checked_weights(path: str | Path, sha256: str, what: str) -> dict:
    """The dict stored in ``path``, once its sha256 equals ``sha256``.

    Args:
        path: the weight file (a torch ``save`` of tensors).
        sha256: the recorded hex digest of the file.
        what: the weights' name in error messages (e.g. "XFeat weights").

    Raises:
        ValueError: naming ``path`` when the digest differs or the file holds no dict.
    """
    path = Path(path)
    data = path.read_bytes()   # read once: the bytes checked are the bytes loaded
    digest = hashlib.sha256(data).hexdigest()
    if digest != sha256:
        raise ValueError(f"{path}: sha256 {digest} is not the recorded {what}' ({sha256})")
    state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    if not isinstance(state, dict):
        raise ValueError(f"{path}: not a state dict")
    return state
