"""The field's metrics (docs/protocol.md section 5): IR, FMR, RR, RRE, RTE, PIR.

Per-pair values here; aggregation (per scene, then the mean over scenes) is in evaluate.
"""

from __future__ import annotations

import numpy as np

from .geometry import transform_points, unproject_pixels
from .types import Intrinsics


def correspondence_residuals_m(
    pixels_xy: np.ndarray, points: np.ndarray, depth_m: np.ndarray, intrinsics: Intrinsics,
    cam_from_cloud: np.ndarray,
) -> np.ndarray:
    """3D distance between each ground-truth-moved point and its pixel back-projected with the query depth.

    Pixels are rounded to the nearest pixel centre to read the depth (the reference's pixels are
    integers already), half to even as ``numpy.round`` does (x = 10.5 reads column 10, 11.5 column
    12); pixels outside the image or without depth get ``inf`` (counted as outliers).

    Returns:
        (M,) float64 distances in metres.
    """
    pixels_xy = np.asarray(pixels_xy, np.float64).reshape(-1, 2)
    if len(pixels_xy) == 0:
        return np.zeros((0,), np.float64)
    col = np.round(pixels_xy[:, 0]).astype(np.int64)
    row = np.round(pixels_xy[:, 1]).astype(np.int64)
    h, w = depth_m.shape
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    z = np.zeros(len(col))
    z[inside] = depth_m[row[inside], col[inside]]
    q = unproject_pixels(col, row, z, intrinsics)
    p = transform_points(cam_from_cloud, np.asarray(points, np.float64).reshape(-1, 3))
    dist = np.linalg.norm(p - q, axis=1)
    dist[~inside | (z <= 0)] = np.inf
    return dist


def inlier_ratio(residuals_m: np.ndarray, threshold_m: float = 0.05) -> float:
    """IR: fraction of correspondences with residual < threshold; 0 when there are none."""
    return float(np.mean(residuals_m < threshold_m)) if len(residuals_m) else 0.0


def rmse_m(points: np.ndarray, cam_from_cloud_gt: np.ndarray, cam_from_cloud_est: np.ndarray) -> float:
    """sqrt(mean ||T_gt p - T_est p||^2) over all points of the input cloud (metres)."""
    p = np.asarray(points, np.float64)
    if len(p) == 0:
        return float("inf")
    d = transform_points(cam_from_cloud_gt, p) - transform_points(cam_from_cloud_est, p)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def nearest_rotation(r: np.ndarray) -> np.ndarray:
    """The rotation matrix closest to ``r`` (SVD projection onto SO(3))."""
    u, _, vt = np.linalg.svd(np.asarray(r, np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_error_deg(r_gt: np.ndarray, r_est: np.ndarray) -> float:
    """RRE = arccos(clip((tr(R_est^T R_gt) - 1) / 2, -1, 1)) in degrees, on rotations projected to SO(3).

    Why the projection: 7-Scenes ground-truth rotations are scaled by up to ~1e-4 (singular values
    0.9999), and arccos near 1 turns that into ~1.4 degrees of error even for R_est = R_gt. The
    reference applies the formula to the raw matrices and inherits that floor; i2pbench does not.
    """
    c = (np.trace(nearest_rotation(r_est).T @ nearest_rotation(r_gt)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_error_raw_deg(r_gt: np.ndarray, r_est: np.ndarray) -> float:
    """The reference's RRE: the same formula on the raw matrices (no projection to SO(3)), so
    numbers can be set beside published ones; on 7-Scenes it has a ~1.4 degree floor (see
    :func:`rotation_error_deg`)."""
    c = (np.trace(np.asarray(r_est, np.float64).T @ np.asarray(r_gt, np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_error_m(t_gt: np.ndarray, t_est: np.ndarray) -> float:
    """RTE = ||t_gt - t_est|| (cloud-to-camera translations, metres)."""
    return float(np.linalg.norm(np.asarray(t_gt) - np.asarray(t_est)))


def patch_inlier_ratio(pred_pairs: np.ndarray, gt_pairs: np.ndarray) -> float:
    """PIR: precision of predicted (image patch, point patch) pairs against the ground-truth set.

    Args:
        pred_pairs: (P, 2) int predicted patch index pairs (duplicates count once).
        gt_pairs: (G, 2) int ground-truth pairs (overlap > 0).
    """
    # as the reference: predicted pairs form a 0/1 matrix (duplicates count once) and the ratio is
    # hits / (predicted + 1e-12), so an exact 48 / 96 lies just below 0.5 for the PMR thresholds
    pred = np.unique(np.asarray(pred_pairs, np.int64).reshape(-1, 2), axis=0)
    if len(pred) == 0:
        return 0.0
    gt = {tuple(x) for x in np.asarray(gt_pairs, np.int64).reshape(-1, 2).tolist()}
    hits = sum(tuple(x) in gt for x in pred.tolist())
    return float(hits / (len(pred) + 1e-12))
