"""Ground-truth pixel-point correspondences (docs/protocol.md section 4), shared by metrics and training."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .geometry import backproject_depth, project_points, transform_points
from .types import Intrinsics


def pixel_point_mutual(
    depth_m: np.ndarray, points: np.ndarray, intrinsics: Intrinsics, cam_from_cloud: np.ndarray,
    radius_2d_px: float = 8.0, radius_3d_m: float = 0.0375,
) -> tuple[np.ndarray, np.ndarray]:
    """Mutual-nearest pixel-point pairs, as ``get_2d3d_correspondences_mutual`` of the reference.

    Every valid pixel is back-projected (with the integer row: the reference's float row division
    is a documented bug), the cloud is moved into the camera by ``cam_from_cloud``; pixel i and
    point j match when each is the other's nearest neighbour in 3D, their 3D distance is below
    ``radius_3d_m`` and the pixel lies within ``radius_2d_px`` of the projection of point j
    (projection truncated toward zero, as the reference).

    Args:
        depth_m: (H, W) float32 depth, 0 = invalid.
        points: (N, 3) cloud points (cloud frame).

    Returns:
        pixels_rc: (K, 2) int64 (row, col) of the matched pixels.
        point_indices: (K,) int64 indices into ``points``.
    """
    img_pts, pix_rc = backproject_depth(depth_m, intrinsics)
    if len(img_pts) == 0 or len(points) == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0,), np.int64)
    cloud = transform_points(cam_from_cloud, np.asarray(points, np.float64))
    img64 = img_pts.astype(np.float64)
    # Every mutual pair (i, j) has i = nearest pixel of j, so it is enough to query the N cloud
    # points against the pixels and then only those candidate pixels against the cloud, instead of
    # all ~300k pixels. Both queries are bounded by the 3D radius: a kept pair is closer than it, so
    # a bounded search finds the same nearest neighbours for every pair that can be kept, and far
    # (invisible) points stop early. Same pairs as the plain mutual test, several times faster.
    d_pi, nn_pi = cKDTree(img64, leafsize=32, balanced_tree=False, compact_nodes=False).query(
        cloud, distance_upper_bound=radius_3d_m, workers=-1)                      # point -> pixel
    near = np.isfinite(d_pi)
    cand = np.unique(nn_pi[near])
    d_c, nn_c = cKDTree(cloud).query(img64[cand], distance_upper_bound=radius_3d_m, workers=-1)  # pixel -> point
    found = np.isfinite(d_c)
    cand, d_c, nn_c = cand[found], d_c[found], nn_c[found]
    mutual = near[nn_c] & (nn_pi[nn_c] == cand)
    keep = mutual & (d_c < radius_3d_m)
    i, j = cand[keep], nn_c[keep]
    proj, front = project_points(cloud[j], intrinsics)
    proj_rc = np.trunc(proj[:, ::-1])                    # (row, col), truncated toward zero
    dist2d = np.linalg.norm(pix_rc[i] - proj_rc, axis=1)
    ok = front & (dist2d < radius_2d_px)
    return pix_rc[i[ok]], j[ok].astype(np.int64)
