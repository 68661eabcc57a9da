"""Reading raw RGB-D files and writing outputs atomically.

Every reader raises :class:`FrameError` with a short machine-readable ``reason`` and the offending
file, so that prepare can skip the frame and count it instead of crashing mid-run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

# Kinect-style depth: 0 and 65535 both mean "no measurement" (docs/protocol.md section 1).
DEPTH_INVALID_VALUES = (0, 65535)
RIGID_TOLERANCE = 1e-2  # |R^T R - I| and |det R - 1| bound; 7-Scenes poses are rigid to ~4e-4


class FrameError(Exception):
    """A raw frame that cannot be used.

    Attributes:
        reason: one of ``missing_color``, ``missing_depth``, ``missing_pose``, ``unreadable_color``,
            ``unreadable_depth``, ``bad_pose``, ``empty_depth``, ``wrong_size``.
        file: the file that caused it.
    """

    def __init__(self, reason: str, file: str | os.PathLike, detail: str = ""):
        self.reason = reason
        self.file = str(file)
        self.detail = detail
        super().__init__(f"{reason}: {file}" + (f" ({detail})" if detail else ""))


def _read_bytes(path: Path, missing_reason: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FrameError(missing_reason, path) from None
    except OSError as exc:  # permissions, I/O errors
        raise FrameError(missing_reason.replace("missing", "unreadable"), path, str(exc)) from None


def _check_complete(data: bytes, path: Path, reason: str) -> None:
    """Reject truncated JPEG/PNG files that OpenCV would still half-decode."""
    if data[:2] == b"\xff\xd8":  # JPEG: must end with the EOI marker (trailing padding allowed)
        if b"\xff\xd9" not in data[-64:]:
            raise FrameError(reason, path, "truncated JPEG (no end-of-image marker)")
    elif data[:8] == b"\x89PNG\r\n\x1a\n":
        if b"IEND" not in data[-16:]:
            raise FrameError(reason, path, "truncated PNG (no IEND chunk)")
    else:
        raise FrameError(reason, path, "not a PNG or JPEG file")


def _imdecode_capturing_stderr(data: bytes, flags: int) -> tuple[np.ndarray | None, str]:
    """``cv2.imdecode`` with file descriptor 2 redirected, so libjpeg's warnings can be read."""
    import sys
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        tmp.seek(0)
        return img, tmp.read().decode("utf-8", "replace")


def _decode(path: str | os.PathLike, kind: str, flags: int) -> np.ndarray:
    """Read, check for truncation and decode an image file; ``kind`` is ``color`` or ``depth``."""
    path = Path(path)
    data = _read_bytes(path, f"missing_{kind}")
    _check_complete(data, path, f"unreadable_{kind}")
    if data[:2] == b"\xff\xd8":
        img, messages = _imdecode_capturing_stderr(data, flags)
        # libjpeg decodes a damaged entropy-coded segment into garbage rows and only warns (on
        # stderr, "Corrupt JPEG data: ..."): such a frame is refused, not half used
        corrupt = [m for m in messages.splitlines() if "Corrupt JPEG data" in m or "Premature end" in m]
        if corrupt:
            raise FrameError(f"unreadable_{kind}", path, f"corrupt JPEG ({corrupt[0].strip()})")
    else:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise FrameError(f"unreadable_{kind}", path, "decoder failed")
    return img


def read_color(path: str | os.PathLike) -> np.ndarray:
    """Read a colour image (PNG or JPEG). Returns (H, W, 3) uint8 RGB."""
    return cv2.cvtColor(_decode(path, "color", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def read_depth_raw(path: str | os.PathLike) -> np.ndarray:
    """Read a 16-bit depth PNG as stored.

    Returns:
        (H, W) uint16 depth in the file's units (millimetres for 7-Scenes and RGB-D V2).
    """
    img = _decode(path, "depth", cv2.IMREAD_UNCHANGED)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise FrameError("unreadable_depth", path, f"expected single-channel uint16, got {img.dtype} {img.shape}")
    return img


def depth_to_metres(raw: np.ndarray, depth_scale: float = 1000.0, max_depth_m: float = 6.0) -> np.ndarray:
    """Convert raw depth to metres with invalid pixels set to 0.

    Args:
        raw: (H, W) uint16 raw depth.
        depth_scale: raw units per metre (1000 for millimetres).
        max_depth_m: depths beyond this are invalid (the reference uses 6 m).

    Returns:
        (H, W) float32 depth in metres, 0 where invalid (0, 65535 or > max_depth_m).
    """
    z = raw.astype(np.float32) / np.float32(depth_scale)
    invalid = np.isin(raw, DEPTH_INVALID_VALUES) | (z > max_depth_m)
    z[invalid] = 0.0
    return z


def parse_matrix_text(text: str) -> np.ndarray:
    """Parse whitespace/tab separated numbers (CRLF allowed) into a float64 array."""
    values = [float(tok) for tok in text.replace(",", " ").split()]
    return np.asarray(values, dtype=np.float64)


def check_rigid(t: np.ndarray, source: str | os.PathLike) -> np.ndarray:
    """Validate a 4x4 rigid transform; raise ``FrameError('bad_pose')`` otherwise."""
    if t.shape != (4, 4):
        raise FrameError("bad_pose", source, f"expected 4x4 matrix, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise FrameError("bad_pose", source, "NaN or inf in pose")
    r = t[:3, :3]
    if (
        np.abs(r.T @ r - np.eye(3)).max() > RIGID_TOLERANCE
        or abs(np.linalg.det(r) - 1.0) > RIGID_TOLERANCE
        or np.abs(t[3] - [0, 0, 0, 1]).max() > 1e-6
    ):
        raise FrameError("bad_pose", source, "not a rigid transform")
    return t


def read_pose(path: str | os.PathLike) -> np.ndarray:
    """Read a 4x4 camera-to-world pose from text (spaces or tabs, LF or CRLF).

    Returns:
        (4, 4) float64 ``world_from_cam``.
    """
    path = Path(path)
    data = _read_bytes(path, "missing_pose")
    try:
        values = parse_matrix_text(data.decode("utf-8", errors="strict"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise FrameError("bad_pose", path, f"cannot parse numbers: {exc}") from None
    if values.size != 16:
        raise FrameError("bad_pose", path, f"expected 16 numbers, found {values.size}")
    return check_rigid(values.reshape(4, 4), path)


def read_intrinsics_file(path: str | os.PathLike) -> np.ndarray:
    """Read ``camera-intrinsics.txt`` (3x3 matrix as text). Returns (3, 3) float64."""
    path = Path(path)
    try:
        values = parse_matrix_text(path.read_bytes().decode("utf-8", errors="strict"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"{path}: not a 3x3 intrinsics matrix as text ({exc})") from None
    if values.size != 9 or not np.all(np.isfinite(values)):
        raise ValueError(f"{path}: expected a 3x3 intrinsics matrix, found {values.size} numbers")
    k = values.reshape(3, 3)
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise ValueError(f"{path}: focal lengths must be positive, got fx = {k[0, 0]:g}, fy = {k[1, 1]:g}")
    if not np.allclose(k[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"{path}: the last row of an intrinsics matrix is 0 0 1, got {' '.join(f'{v:g}' for v in k[2])}")
    return k


# ---------------------------------------------------------------------------------------------
# atomic outputs: write to a temporary name in the same folder, then os.replace, so a killed run
# never leaves a truncated file that looks finished.


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    import io as _io

    buf = _io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def format_matrix(m: np.ndarray) -> str:
    """Text form of a matrix, one row per line, full float64 precision (deterministic)."""
    return "\n".join(" ".join(repr(float(v)) for v in row) for row in np.asarray(m)) + "\n"


def file_sha256(path: str | Path, length: int = 64) -> str:
    """sha256 of a file's bytes (hex, first ``length`` digits); raises OSError when unreadable."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:length]


class UntrustedFileError(ValueError):
    """A torch file that would need arbitrary unpickling to load (refused)."""


def load_torch_file(path: str | Path, map_location: str = "cpu", what: str = "checkpoint") -> Any:
    """Load a ``.pt`` file with torch's weights-only unpickler, never the general one.

    Checkpoints are files people download from strangers, and a general unpickle runs whatever
    code the file names. Tensors, dicts, lists, numbers and strings (all i2pbench and official
    2D3D-MATR checkpoints need) load; anything else is refused.

    Raises:
        FileNotFoundError: no such file. IsADirectoryError: a folder was given.
        UntrustedFileError: the file holds other Python objects (refused, with what it named).
        ValueError: truncated or not a torch file (the message names the file).
    """
    import pickle

    import torch

    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a directory, expected a {what} file (.pt / .pth)")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {what} file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else type(exc).__name__
        raise UntrustedFileError(
            f"{path}: refused: this {what} holds Python objects other than tensors and plain types, and "
            f"i2pbench never unpickles those (loading them could run code). If you trust its source, "
            f"re-save just its weights elsewhere: torch.save({{'model': torch.load(p, weights_only=False)"
            f"['model']}}, 'clean.pt'). ({first})") from None
    except Exception as exc:  # truncated, not a zip / torch file, ...
        raise ValueError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})") from None
