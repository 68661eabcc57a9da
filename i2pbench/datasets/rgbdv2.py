"""UW RGB-D Scenes V2, in either of its two public layouts.

- 3DMatch-release layout: ``rgbd-scenes-v2-scene_XX/seq-01/frame-XXXXXX.{color.png,depth.png,pose.txt}``
  with ``camera-intrinsics.txt`` in the scene folder (poses camera-to-world).
- Original UW layout: ``imgs/scene_XX/NNNNN-color.png`` and ``NNNNN-depth.png``, poses in
  ``pc/XX.pose``, one line per frame: quaternion ``w x y z`` then translation ``x y z``
  (camera-to-world, the UW convention).

Both are exposed as scene ``rgbd-scenes-v2-scene_XX``, sequence ``seq-01``, so results from either
layout line up. Split by scene number from the card (1-8 train, 9-10 val, 11-14 test).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..files import FrameError, check_rigid, parse_matrix_text
from ..protocol import Protocol
from ..protocol_spec import SplitSpec
from ..types import FrameRef, SequenceRef
from . import DatasetLayoutError
from .sevenscenes import find_intrinsics, list_frames

_RELEASE_SCENE = re.compile(r"^rgbd-scenes-v2-scene_(\d+)$")
_UW_SCENE = re.compile(r"^scene_(\d+)$")
_UW_FRAME = re.compile(r"^(\d+)-(color|depth)\.png$")

LAYOUT_HINT = (
    "either <root>/rgbd-scenes-v2-scene_XX/seq-01/frame-XXXXXX.{color.png,depth.png,pose.txt} "
    "or <root>/imgs/scene_XX/NNNNN-{color,depth}.png with <root>/pc/XX.pose"
)


def quaternion_pose(values: np.ndarray, source: str) -> np.ndarray:
    """4x4 pose from ``w x y z tx ty tz``; rejects non-finite or non-unit quaternions."""
    if values.size != 7 or not np.all(np.isfinite(values)):
        raise FrameError("bad_pose", source, "expected 7 finite numbers (w x y z tx ty tz)")
    w, x, y, z = values[:4]
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > 1e-2:
        raise FrameError("bad_pose", source, f"quaternion norm {norm:.4f} is not 1")
    w, x, y, z = values[:4] / norm
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = values[4:]
    return check_rigid(pose, source)


def _split_of_scene(number: int, split_cfg: SplitSpec) -> str | None:
    for split in ("train", "val", "test"):
        if number in getattr(split_cfg, split):
            return split
    return None


def _discover_release(root: Path, protocol: Protocol, notes: list[dict]) -> list[SequenceRef]:
    out = []
    for scene_dir in sorted(d for d in root.iterdir() if d.is_dir() and _RELEASE_SCENE.match(d.name)):
        number = int(_RELEASE_SCENE.match(scene_dir.name).group(1))
        split = _split_of_scene(number, protocol.split)
        intr = find_intrinsics([scene_dir / "camera-intrinsics.txt", root / "camera-intrinsics.txt"], protocol)
        for seq_dir in sorted(d for d in scene_dir.iterdir() if d.is_dir() and d.name.startswith("seq-")):
            if split is None:
                notes.append({"scene": scene_dir.name, "sequence": seq_dir.name, "reason": "scene in no split"})
                continue
            frames = list_frames(seq_dir, scene_dir.name, seq_dir.name)
            out.append(SequenceRef(scene_dir.name, seq_dir.name, frames, intr, {f.index: split for f in frames}))
    return out


def _discover_uw(root: Path, protocol: Protocol, notes: list[dict]) -> list[SequenceRef]:
    out = []
    imgs = root / "imgs"
    for scene_dir in sorted(d for d in imgs.iterdir() if d.is_dir() and _UW_SCENE.match(d.name)):
        number = int(_UW_SCENE.match(scene_dir.name).group(1))
        scene = f"rgbd-scenes-v2-scene_{number:02d}"
        split = _split_of_scene(number, protocol.split)
        if split is None:
            notes.append({"scene": scene, "sequence": "seq-01", "reason": "scene in no split"})
            continue
        files: dict[int, dict[str, Path]] = {}
        for path in scene_dir.iterdir():
            m = _UW_FRAME.match(path.name)
            if m:
                files.setdefault(int(m.group(1)), {})[m.group(2)] = path
        pose_file = root / "pc" / f"{number:02d}.pose"
        poses: list[np.ndarray | None] = []
        pose_errors: dict[int, str] = {}
        if pose_file.is_file():
            for i, line in enumerate(pose_file.read_text().splitlines()):
                if not line.strip():
                    continue
                try:
                    poses.append(quaternion_pose(parse_matrix_text(line), f"{pose_file}:{i + 1}"))
                except (FrameError, ValueError) as exc:
                    poses.append(None)
                    pose_errors[len(poses) - 1] = str(exc)
        else:
            notes.append({"scene": scene, "sequence": "seq-01", "reason": f"missing pose file {pose_file}"})
        frames = []
        for idx in sorted(files):
            pose = poses[idx] if idx < len(poses) else None
            frames.append(FrameRef(
                scene, "seq-01", idx, files[idx].get("color"), files[idx].get("depth"), None,
                pose=pose, pose_source=f"{pose_file}:{idx + 1}", pose_error=pose_errors.get(idx, ""),
            ))
        intr = find_intrinsics([scene_dir / "camera-intrinsics.txt", root / "camera-intrinsics.txt"], protocol)
        out.append(SequenceRef(scene, "seq-01", frames, intr, {f.index: split for f in frames}))
    return out


def discover(root: Path, protocol: Protocol) -> tuple[list[SequenceRef], list[dict]]:
    notes: list[dict] = []
    if (root / "imgs").is_dir():
        sequences = _discover_uw(root, protocol, notes)
    else:
        sequences = _discover_release(root, protocol, notes)
    if not sequences:
        raise DatasetLayoutError(f"no RGB-D Scenes V2 scene found under {root}; expected {LAYOUT_HINT}")
    return sequences, notes
