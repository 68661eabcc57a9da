"""In-memory test scenes small enough to check by hand (no files)."""

from __future__ import annotations

import numpy as np

from i2pbench.geometry import backproject_depth, invert_rigid, transform_points
from i2pbench.types import Intrinsics, Pair, Target

K = Intrinsics(585.0, 585.0, 320.0, 240.0)


def rotation_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def known_transform() -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation_z(20.0) @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    t[:3, 3] = [0.3, -0.2, 0.5]
    return t


def box_scene(cam_from_cloud: np.ndarray | None = None, stride: int = 8):
    """A camera looking at a tilted floor and a box: depth map, and a cloud made from the depth.

    Returns:
        pair, target, cam_points (N, 3) (the cloud in the camera frame).
    """
    t = np.eye(4) if cam_from_cloud is None else cam_from_cloud
    rows, cols = np.mgrid[0:480, 0:640]
    depth = (2.0 + 0.002 * rows + 0.001 * cols).astype(np.float32)  # slanted plane, 2.0-3.6 m
    depth[150:300, 200:400] = 1.5                                     # a box face in front
    depth[:10, :10] = 0.0                                             # a hole
    cam_pts, _ = backproject_depth(depth, K, stride)
    cloud = transform_points(invert_rigid(t), cam_pts.astype(np.float64)).astype(np.float32)
    image = np.zeros((480, 640, 3), np.uint8)
    image[..., 0] = (cols * 7 % 256).astype(np.uint8)
    image[..., 1] = (rows * 5 % 256).astype(np.uint8)
    pair = Pair("box-0", "box", image, K, cloud, None, seed=7)
    return pair, Target(t, depth, 1.0), cam_pts
