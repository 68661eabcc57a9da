"""Pose solvers. Every OpenCV and pycolmap call of the project lives here.

Pixel convention at the boundary: i2pbench pixels are (x, y) with integer values at pixel
centres, which is OpenCV's convention; COLMAP puts the centre of the top-left pixel at
(0.5, 0.5), so 0.5 is added before calling pycolmap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .types import Intrinsics

MIN_CORRESPONDENCES = 4


@dataclass
class PoseResult:
    """Outcome of one solve.

    Attributes:
        success: False when the solver failed or had fewer than 4 correspondences.
        cam_from_cloud: (4, 4) float64 estimate (identity when not successful).
        num_inliers: RANSAC inliers.
        reason: why it failed ("" on success).
    """

    success: bool
    cam_from_cloud: np.ndarray
    num_inliers: int = 0
    reason: str = ""


def _fail(reason: str) -> PoseResult:
    return PoseResult(False, np.eye(4), 0, reason)


def solve_pnp_opencv(
    pixels_xy: np.ndarray, points: np.ndarray, intrinsics: Intrinsics, reprojection_px: float = 8.0,
    max_iterations: int = 50000, confidence: float = 0.99,
) -> PoseResult:
    """The reference's PnP: ``cv2.solvePnPRansac`` with P3P, 8 px, 50,000 iterations cap, default
    confidence 0.99 (RANSAC stops early), no distortion; OpenCV refines on the inliers. OpenCV seeds
    its RANSAC with a constant, so the result depends only on the input order. The reference
    ignores the success flag; here a failure is a failure (counted as not registered).

    Args:
        pixels_xy: (M, 2) float pixels (x, y).
        points: (M, 3) float cloud points.
    """
    import cv2

    if len(pixels_xy) < MIN_CORRESPONDENCES:
        return _fail(f"fewer than {MIN_CORRESPONDENCES} correspondences")
    try:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            np.ascontiguousarray(points, np.float64), np.ascontiguousarray(pixels_xy, np.float64),
            intrinsics.matrix, np.zeros(4), iterationsCount=int(max_iterations),
            reprojectionError=float(reprojection_px), confidence=float(confidence), flags=cv2.SOLVEPNP_P3P)
    except cv2.error as exc:
        return _fail(f"OpenCV error: {str(exc).strip().splitlines()[-1]}")
    if not ok or inliers is None or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return _fail("RANSAC found no pose")
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.reshape(3)
    return PoseResult(True, t, int(len(inliers)))


def solve_pnp_pycolmap(
    pixels_xy: np.ndarray, points: np.ndarray, intrinsics: Intrinsics, reprojection_px: float = 8.0,
    max_iterations: int = 50000, confidence: float = 0.99, seed: int = 0,
) -> PoseResult:
    """pycolmap's LO-RANSAC absolute pose (P3P minimal solver, local optimisation), seeded."""
    import pycolmap

    if len(pixels_xy) < MIN_CORRESPONDENCES:
        return _fail(f"fewer than {MIN_CORRESPONDENCES} correspondences")
    cam = pycolmap.Camera(model="PINHOLE", width=intrinsics.width, height=intrinsics.height,
                          params=[intrinsics.fx, intrinsics.fy, intrinsics.cx + 0.5, intrinsics.cy + 0.5])
    opts = pycolmap.AbsolutePoseEstimationOptions()
    opts.ransac.max_error = float(reprojection_px)
    opts.ransac.max_num_trials = int(max_iterations)
    opts.ransac.confidence = float(confidence)
    opts.ransac.random_seed = int(seed)
    try:
        res = pycolmap.estimate_absolute_pose(np.asarray(pixels_xy, np.float64) + 0.5,
                                              np.asarray(points, np.float64), cam, opts)
    except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError from C++
        return _fail(f"pycolmap error: {exc}")
    if res is None:
        return _fail("LO-RANSAC found no pose")
    t = np.eye(4)
    t[:3, :] = res["cam_from_world"].matrix()
    return PoseResult(True, t, int(res["num_inliers"]))


SOLVERS = {"opencv": solve_pnp_opencv, "pycolmap": solve_pnp_pycolmap}


def solve(solver: str, pixels_xy, points, intrinsics, seed: int = 0, **kw) -> PoseResult:
    """Dispatch by name; ``seed`` shuffles the input order for OpenCV (its RANSAC is seeded by a
    constant) and seeds pycolmap's RANSAC. Seed 0 keeps the given order (the reference)."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r} (known: {', '.join(SOLVERS)})")
    pixels_xy, points = np.asarray(pixels_xy), np.asarray(points)
    if solver == "opencv":
        if seed:
            order = np.random.default_rng(seed).permutation(len(pixels_xy))
            pixels_xy, points = pixels_xy[order], points[order]
        return solve_pnp_opencv(pixels_xy, points, intrinsics, **kw)
    return solve_pnp_pycolmap(pixels_xy, points, intrinsics, seed=seed, **kw)
