"""Small geometry helpers: back-projection, rigid transforms, projection, voxel barycentres."""

from __future__ import annotations

import numpy as np

from .types import Intrinsics


def pixel_grid(height: int, width: int, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel coordinates of a strided grid.

    Returns:
        rows, cols: (H', W') int arrays, ``rows[i, j] = i * stride``, ``cols[i, j] = j * stride``.
    """
    rows, cols = np.meshgrid(np.arange(0, height, stride), np.arange(0, width, stride), indexing="ij")
    return rows, cols


def backproject_depth(
    depth_m: np.ndarray, intrinsics: Intrinsics, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project valid depth pixels into the camera frame.

    Uses the integer pixel row and column (the reference's numpy back-projection divides the row
    with float division: docs/protocol.md section 4, BUG; we use the correct integer row).

    Args:
        depth_m: (H, W) float32 depth in metres, 0 where invalid.
        intrinsics: pinhole intrinsics of the depth camera.
        stride: take every ``stride``-th row and column (1 = every pixel).

    Returns:
        points: (N, 3) float32 camera-frame points in metres.
        pixels_rc: (N, 2) int64 (row, col) of each point.
    """
    rows, cols = pixel_grid(depth_m.shape[0], depth_m.shape[1], stride)
    z = depth_m[::stride, ::stride]
    valid = z > 0
    r = rows[valid]
    c = cols[valid]
    zv = z[valid].astype(np.float32)
    x = (c.astype(np.float32) - np.float32(intrinsics.cx)) * zv / np.float32(intrinsics.fx)
    y = (r.astype(np.float32) - np.float32(intrinsics.cy)) * zv / np.float32(intrinsics.fy)
    return np.stack([x, y, zv], axis=1), np.stack([r, c], axis=1).astype(np.int64)


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform: ``R @ p + t`` for each row of (N, 3) ``points``.

    The result keeps the dtype of ``points``.
    """
    t = np.asarray(transform)
    rot = t[:3, :3].astype(points.dtype, copy=False)
    trans = t[:3, 3].astype(points.dtype, copy=False)
    return points @ rot.T + trans


def invert_rigid(transform: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform (float64), exact for rotation matrices."""
    t = np.asarray(transform, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def project_points(points_cam: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points.

    Args:
        points_cam: (N, 3) points in the camera frame (metres).

    Returns:
        pixels_xy: (N, 2) float64 (x, y) pixel coordinates (garbage where ``in_front`` is False).
        in_front: (N,) bool, z > 0.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    z = p[:, 2]
    in_front = z > 1e-9
    zs = np.where(in_front, z, 1.0)
    x = intrinsics.fx * p[:, 0] / zs + intrinsics.cx
    y = intrinsics.fy * p[:, 1] / zs + intrinsics.cy
    return np.stack([x, y], axis=1), in_front


def unproject_pixels(cols: np.ndarray, rows: np.ndarray, z: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame points of pixels at depths ``z`` (the inverse of :func:`project_points`).

    Args:
        cols, rows: (N,) pixel column (x) and row (y), integer or float.
        z: (N,) depth in metres.

    Returns:
        (N, 3) float64 points (x, y, z) in metres.
    """
    return np.stack([(cols - intrinsics.cx) * z / intrinsics.fx, (rows - intrinsics.cy) * z / intrinsics.fy,
                     np.asarray(z, np.float64)], 1)


_KEY_OFFSET = 1 << 20  # voxel keys are shifted to be non-negative: +-2^20 voxels per axis
_KEY_SPAN = 1 << 21


def _voxel_sums(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-voxel key, coordinate sum (float64) and point count, keys sorted ascending."""
    p = np.asarray(points, dtype=np.float64)
    keys = np.floor(p / voxel_size).astype(np.int64) + _KEY_OFFSET
    if keys.size and (keys.min() < 0 or keys.max() >= _KEY_SPAN):
        raise ValueError(f"points span more than {_KEY_SPAN} voxels of {voxel_size} m per axis")
    flat = (keys[:, 0] * _KEY_SPAN + keys[:, 1]) * _KEY_SPAN + keys[:, 2]
    uniq, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=p[:, a], minlength=len(uniq)) for a in range(3)], axis=1)
    return uniq, sums, counts


def voxel_barycentres(points: np.ndarray | list[np.ndarray], voxel_size: float) -> np.ndarray:
    """Replace the points of each voxel by their barycentre, deterministically.

    open3d's voxel_down_sample returns the same barycentres, but its output order follows a hash
    map and its sums run in parallel, so two runs can differ in order and in the last bits; prepare
    promises byte-identical outputs, so this sorts voxels by key and sums in float64. A list of
    arrays (one per frame) is reduced per array first, then merged: the barycentre is exact
    (sums and counts add up) and sorting many small arrays is faster than one large one.

    Args:
        points: (N, 3) float points in metres, or a list of such arrays.
        voxel_size: voxel edge in metres.

    Returns:
        (M, 3) float32 barycentres, sorted by voxel key (x, then y, then z).
    """
    parts = [points] if isinstance(points, np.ndarray) else list(points)
    parts = [p for p in parts if len(p)]
    if not parts:
        return np.zeros((0, 3), np.float32)
    reduced = [_voxel_sums(p, voxel_size) for p in parts]
    if len(reduced) == 1:
        _, sums, counts = reduced[0]
    else:
        keys = np.concatenate([r[0] for r in reduced])
        uniq, inverse = np.unique(keys, return_inverse=True)
        all_sums = np.concatenate([r[1] for r in reduced])
        sums = np.stack([np.bincount(inverse, weights=all_sums[:, a], minlength=len(uniq)) for a in range(3)], 1)
        counts = np.bincount(inverse, weights=np.concatenate([r[2] for r in reduced]), minlength=len(uniq))
    return (sums / counts[:, None]).astype(np.float32)
