"""The KPConv graph pyramid, built in the data pipeline with scipy (no compiled extension).

Level 0 is the input cloud; level i is the grid subsampling (voxel barycentres, grid origin at
``floor(min / voxel) * voxel``) of level i-1 at ``base_voxel * 2^i`` (5, 10, 20 cm). For each level,
radius neighbours within the level (radius ``base_radius * 2^i``), subsampling neighbours (queries
from level i+1 in level i, radius ``r_i``) and upsampling neighbours (queries from level i in level
i+1, radius ``2 r_i``), sorted by distance, truncated to the calibrated neighbour limits and padded
with the support count (the reference's conventions, fixture README section 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np
from scipy.spatial import cKDTree

from i2pbench.subsample import subsample_levels


def radius_neighbors(queries: np.ndarray, supports: np.ndarray, radius: float, limit: int) -> np.ndarray:
    """Up to ``limit`` supports strictly within ``radius`` of each query, nearest first.

    Returns:
        (M, limit) int64 support indices, padded with ``len(supports)``.
    """
    if len(supports) == 0 or len(queries) == 0:
        return np.full((len(queries), limit), len(supports), np.int64)
    tree = cKDTree(np.asarray(supports, np.float64))
    _, idx = tree.query(np.asarray(queries, np.float64), k=limit, distance_upper_bound=radius, workers=-1)
    return np.asarray(idx, np.int64).reshape(len(queries), limit)  # missing entries are len(supports)


@dataclass
class GraphPyramid:
    """points[i] (N_i, 3) float32; neighbors[i] (N_i, L_i); subsampling[i] (N_{i+1}, L_i);
    upsampling[i] (N_i, L_{i+1}); all int64, padded with the support count."""

    points: list[np.ndarray]
    neighbors: list[np.ndarray]
    subsampling: list[np.ndarray]
    upsampling: list[np.ndarray]


def build_pyramid(points: np.ndarray, neighbor_limits: list[int], num_stages: int = 4, base_voxel_m: float = 0.025,
                  base_radius_m: float = 0.0625, levels: list[np.ndarray] | None = None) -> GraphPyramid:
    """The full graph pyramid of one cloud; ``levels`` lets a caller supply precomputed level points
    (e.g. the reference's, whose order cannot be reproduced)."""
    levels = levels if levels is not None else subsample_levels(points, num_stages, base_voxel_m)
    nb, sub, up = [], [], []
    for i in range(num_stages):
        r = base_radius_m * 2 ** i
        nb.append(radius_neighbors(levels[i], levels[i], r, neighbor_limits[i]))
        if i < num_stages - 1:
            sub.append(radius_neighbors(levels[i + 1], levels[i], r, neighbor_limits[i]))
            up.append(radius_neighbors(levels[i], levels[i + 1], 2 * r, neighbor_limits[i + 1]))
    return GraphPyramid(levels, nb, sub, up)


def calibrate_neighbor_limits(clouds: Iterable[np.ndarray], num_stages: int = 4, base_voxel_m: float = 0.025,
                              base_radius_m: float = 0.0625, keep_ratio: float = 0.8,
                              sample_threshold: int = 2000) -> list[int]:
    """Neighbour limits as the reference calibrates them: histograms of radius-neighbour counts
    (self included) per level, capped at ceil(4/3 pi (r / voxel + 1)^3) = 180 bins (counts at or
    above the cap are dropped, as in the reference), accumulated over training clouds until every
    level has seen more than ``sample_threshold`` points; the limit is the number of bins whose
    cumulative count stays below ``keep_ratio`` of the total."""
    cap = int(np.ceil(4 / 3 * np.pi * (base_radius_m / base_voxel_m + 1) ** 3))
    hists = np.zeros((num_stages, cap), np.int64)
    for cloud in clouds:
        levels = subsample_levels(cloud, num_stages, base_voxel_m)
        for i, lv in enumerate(levels):
            r = np.nextafter(base_radius_m * 2 ** i, 0)  # strict: squared distance < r^2
            counts = cKDTree(np.asarray(lv, np.float64)).query_ball_point(lv, r, return_length=True, workers=-1)
            hists[i] += np.bincount(counts, minlength=cap)[:cap]
        if hists.sum(1).min() > sample_threshold:
            break
    cum = np.cumsum(hists.T, axis=0)
    return [int(v) for v in np.sum(cum < keep_ratio * cum[cap - 1, :], axis=0)]
