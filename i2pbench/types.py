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
