"""Plain data types shared by the pipeline steps.

Conventions used everywhere in i2pbench:
- Transforms are 4x4 float64 matrices named by direction: ``cam_from_cloud`` maps a point given in
  the cloud frame to the camera frame, ``p_cam = R @ p + t``. ``world_from_cam`` is a camera pose
  (7-Scenes' ``.pose.txt`` files store exactly this).
- Pixels are (x, y) = (column, row) floats; integer pixel grids are indexed ``[row, col]``.
- Depth is metres as float32 once read; 0 marks an invalid pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels.

    Attributes:
        fx, fy: focal lengths (px).
        cx, cy: principal point (px), x = column, y = row.
        width, height: image size (px).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 640
    height: int = 480

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 calibration matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, k: np.ndarray, width: int = 640, height: int = 480) -> "Intrinsics":
        k = np.asarray(k, dtype=np.float64)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width, height)


@dataclass(frozen=True)
class FrameRef:
    """The files of one raw RGB-D frame, before anything is read.

    Attributes:
        scene: scene name (e.g. ``redkitchen``).
        sequence: sequence name in the output layout (``seq-01``).
        index: frame number inside the sequence.
        color_file, depth_file: image paths (either may be None when missing on disk).
        pose: where the camera-to-world pose comes from: a ``.pose.txt`` path, or an
            in-memory (4, 4) array for formats that keep all poses in one file.
    """

    scene: str
    sequence: str
    index: int
    color_file: Path | None
    depth_file: Path | None
    pose_file: Path | None = None
    pose: np.ndarray | None = field(default=None, compare=False, repr=False)
    pose_source: str = ""  # file the in-memory pose was read from (for error messages)
    pose_error: str = ""  # why the in-memory pose was rejected, when it was


@dataclass
class SequenceRef:
    """One raw sequence: its frames in order, its intrinsics and its split assignment.

    Attributes:
        scene, sequence: names in the output layout.
        frames: frame references sorted by index.
        intrinsics: the depth camera's intrinsics.
        split_of_frame: callable-free mapping decided by the protocol: frame index -> split name
            (``train``/``val``/``test``) or None when the frame is outside the protocol.
    """

    scene: str
    sequence: str
    frames: list[FrameRef]
    intrinsics: Intrinsics
    split_of_frame: dict[int, str | None] = field(default_factory=dict)


@dataclass
class SkipRecord:
    """A raw frame that prepare could not use, with the reason and the offending file."""

    scene: str
    sequence: str
    index: int
    reason: str
    file: str
    detail: str = ""


@dataclass
class Pair:
    """What a matcher may see of one image/point-cloud pair (never the ground truth).

    Attributes:
        pair_id: manifest id.
        scene: scene name.
        image: (H, W, 3) uint8 RGB image.
        intrinsics: camera intrinsics of the image.
        points: (N, 3) float32 cloud points in the cloud's own frame (metres), after the
            protocol's point subsampling and any occlusion.
        depth: (H, W) float32 metres, only when the protocol grants depth to matchers, else None.
        seed: a per-pair integer for matchers that sample (stable across runs).
    """

    pair_id: str
    scene: str
    image: np.ndarray
    intrinsics: Intrinsics
    points: np.ndarray
    depth: np.ndarray | None = None
    seed: int = 0


@dataclass
class Target:
    """Ground truth of a pair, kept away from matchers.

    Attributes:
        cam_from_cloud: (4, 4) float64 ground-truth transform, ``p_cam = R p + t``.
        depth: (H, W) float32 query depth in metres (0 = invalid), used by the metrics.
        overlap: the pair's recorded overlap.
    """

    cam_from_cloud: np.ndarray
    depth: np.ndarray
    overlap: float = 0.0


@dataclass
class Correspondences:
    """A matcher's output.

    Attributes:
        pixels: (M, 2) float32 pixel coordinates in (x, y) = (column, row) order; integer values
            are pixel centres (OpenCV's convention; pycolmap's +0.5 is applied at its boundary).
        points: (M, 3) float32 cloud points (cloud frame, metres).
        scores: (M,) float32 confidence, higher is better.
        extras: optional named arrays (e.g. ``patch_pairs`` (P, 2) int64 for PIR).
    """

    pixels: np.ndarray
    points: np.ndarray
    scores: np.ndarray
    extras: dict = field(default_factory=dict)

    @classmethod
    def empty(cls) -> "Correspondences":
        return cls(np.zeros((0, 2), np.float32), np.zeros((0, 3), np.float32), np.zeros((0,), np.float32))

    def __len__(self) -> int:
        return len(self.pixels)

    def check(self) -> "Correspondences":
        """Raise ValueError unless shapes agree and values are finite; returns self (float32 arrays)."""
        self.pixels = np.asarray(self.pixels, np.float32).reshape(-1, 2)
        self.points = np.asarray(self.points, np.float32).reshape(-1, 3)
        self.scores = np.asarray(self.scores, np.float32).reshape(-1)
        if not (len(self.pixels) == len(self.points) == len(self.scores)):
            raise ValueError(f"correspondence arrays disagree: {len(self.pixels)} pixels, "
                             f"{len(self.points)} points, {len(self.scores)} scores")
        for name in ("pixels", "points", "scores"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"non-finite values in correspondences.{name}")
        return self
