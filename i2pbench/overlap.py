"""Image-to-fragment overlap, the quantity pairs are selected by.

Definition (a protocol parameter set, docs/protocol.md section 2): the fraction of the image's valid
back-projected depth pixels that have a fragment point within ``radius_m`` once the fragment is
moved into the camera frame by ``cam_from_cloud``. With ``pixel_stride > 1`` the fraction is taken
over the strided pixel grid (every k-th row and column); on the shared real frames stride 2
differs from stride 1 by < 0.005 and is 3x faster (``tests/test_prepare_real.py`` checks 0.05).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .geometry import invert_rigid, transform_points


class FragmentIndex:
    """A fragment with its KD-tree and bounding box, reused for every image it is tested against.

    Args:
        points: (N, 3) float32 fragment points in the fragment frame (metres).
    """

    def __init__(self, points: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64)
        self.tree = cKDTree(self.points) if len(self.points) else None
        self.lo = self.points.min(axis=0) if len(self.points) else None
        self.hi = self.points.max(axis=0) if len(self.points) else None

    def overlap(self, image_points_cam: np.ndarray, cam_from_cloud: np.ndarray, radius_m: float,
                threshold: float | None = None) -> float | None:
        """Fraction of image points with a fragment point within ``radius_m``.

        Args:
            image_points_cam: (M, 3) back-projected valid pixels, camera frame.
            cam_from_cloud: (4, 4) transform of the fragment into the camera frame.
            threshold: when given, return None as soon as a bounding-box bound proves the overlap
                is below it (saves the KD-tree query for far-apart pairs).

        Returns:
            the overlap in [0, 1], or None when culled below ``threshold``.
        """
        if self.tree is None or len(image_points_cam) == 0:
            return 0.0
        q = transform_points(invert_rigid(cam_from_cloud), np.asarray(image_points_cam, np.float64))
        inside = np.all((q >= self.lo - radius_m) & (q <= self.hi + radius_m), axis=1)
        if threshold is not None and inside.mean() < threshold:
            return None
        dist, _ = self.tree.query(q[inside], k=1, distance_upper_bound=radius_m)
        return float(np.count_nonzero(np.isfinite(dist)) / len(q))
