"""Grid subsampling of point clouds: the point levels (and coarse nodes) of 2D3D-MATR's protocol.

The harness needs these for the patch-level ground truth (PIR: point patches are built around the
last level's nodes); the teacher's KPConv graph pyramid (``i2pbench_matchers.matr.pyramid``)
builds its neighbour tables on the same levels.
"""

from __future__ import annotations

import numpy as np


def grid_subsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Voxel barycentres with the grid origin at ``floor(min / voxel) * voxel`` (the reference's op).

    The output order is by voxel key (the reference's hash-map order cannot be reproduced).
    """
    p = np.asarray(points, np.float64)
    if len(p) == 0:
        return np.zeros((0, 3), np.float32)
    origin = np.floor(p.min(0) / voxel_size) * voxel_size
    keys = np.floor((p - origin) / voxel_size).astype(np.int64)
    span = keys.max(0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    uniq, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    out = np.stack([np.bincount(inv, weights=p[:, a], minlength=len(uniq)) for a in range(3)], 1) / counts[:, None]
    return out.astype(np.float32)


def subsample_levels(points: np.ndarray, num_stages: int = 4, base_voxel_m: float = 0.025) -> list[np.ndarray]:
    """[level 0 = input, level 1 at 2 * base voxel, ...]: (N_i, 3) float32 each."""
    levels = [np.asarray(points, np.float32)]
    for i in range(1, num_stages):
        levels.append(grid_subsample(levels[-1], base_voxel_m * 2 ** i))
    return levels
