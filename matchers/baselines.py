"""Trivial matchers that pin the metrics: an oracle built from the ground truth, and random pairs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from i2pbench.groundtruth import pixel_point_mutual
from i2pbench.matcher import Matcher
from i2pbench.metrics import correspondence_residuals_m
from i2pbench.types import Correspondences, Pair, Target


@dataclass(frozen=True)
class OracleParams:
    pixel_noise_px: float = field(default=0.0, metadata={"help": "std of Gaussian noise added to the pixels"})
    outlier_ratio: float = field(default=0.0, metadata={"help": "share of correspondences replaced by wrong ones"})
    count: int = field(default=0, metadata={"help": "correspondences (0 = every ground-truth pair)"})
    seed: int = field(default=0, metadata={"help": "sampling seed (combined with the pair's)"})
    patches: bool = field(default=False, metadata={"help": "also return the ground-truth patch pairs (PIR = 1)"})
    grid: tuple[int, int] = field(default=(24, 32), metadata={"help": "coarse image grid for patches"})

    def __post_init__(self):
        if not 0.0 <= self.outlier_ratio <= 1.0:
            raise ValueError(f"outlier_ratio must be in [0, 1], got {self.outlier_ratio}")
        if self.pixel_noise_px < 0 or self.count < 0:
            raise ValueError("pixel_noise_px and count must be >= 0")


@dataclass(frozen=True)
class RandomParams:
    count: int = field(default=1000, metadata={"help": "correspondences per pair"})
    seed: int = field(default=0, metadata={"help": "sampling seed (combined with the pair's)"})

    def __post_init__(self):
        if self.count < 0:
            raise ValueError(f"count must be >= 0, got {self.count}")


class OracleMatcher(Matcher):
    """ORACLE: exact ground-truth pixel-point pairs (mutual nearest, 8 px / 3.75 cm), optionally
    degraded. It reads the ground truth, so every result that uses it is marked as an oracle.

    Params:
        pixel_noise_px: std of Gaussian noise added to the pixels (default 0).
        outlier_ratio: fraction of correspondences replaced by wrong ones (residual >= 5 cm).
        count: number of correspondences (0 = all ground-truth pairs; else sampled with replacement
            when there are fewer).
        seed: sampling seed (combined with the pair's seed).
        patches: also return the ground-truth patch pairs (``patch_pairs``, ``pcd_nodes`` extras), so
            that PIR is 1 by construction (default False: patch ground truth costs ~1 s per pair).
        grid: coarse image grid for ``patches`` (default 24x32, the 480x640 preset).
    """

    name = "oracle"
    description = "ORACLE (reads ground truth): exact GT pixel-point pairs with optional noise/outliers"
    uses_ground_truth = True
    Params = OracleParams

    def match(self, pair: Pair, target: Target | None = None) -> Correspondences:
        if target is None:
            raise ValueError("the oracle needs the ground truth (Target)")
        p = self.opts
        rng = np.random.default_rng([p.seed, pair.seed])
        rc, idx = pixel_point_mutual(target.depth, pair.points, pair.intrinsics, target.cam_from_cloud)
        if len(idx) == 0:
            return Correspondences.empty()
        if p.count > 0:
            sel = rng.choice(len(idx), p.count, replace=len(idx) < p.count)
            rc, idx = rc[sel], idx[sel]
        pixels = rc[:, ::-1].astype(np.float64)
        if p.pixel_noise_px > 0:
            pixels = pixels + rng.normal(0, p.pixel_noise_px, pixels.shape)
        points = pair.points[idx].astype(np.float64)
        n_out = int(round(p.outlier_ratio * len(points)))
        if n_out:
            bad = rng.choice(len(points), n_out, replace=False)
            todo = bad
            for _ in range(50):  # redraw until every replaced pair really is an outlier
                points[todo] = pair.points[rng.integers(0, len(pair.points), len(todo))]
                res = correspondence_residuals_m(pixels[todo], points[todo], target.depth, pair.intrinsics,
                                                 target.cam_from_cloud)
                todo = todo[res < 0.05]
                if len(todo) == 0:
                    break
        scores = rng.uniform(0.5, 1.0, len(points))
        extras = {}
        if p.patches:
            from i2pbench.patches import patch_ground_truth, point_nodes

            nodes = point_nodes(pair.points)[-1]
            gt = patch_ground_truth(target.depth, pair.points, nodes, pair.intrinsics, target.cam_from_cloud,
                                    tuple(p.grid))
            extras = {"patch_pairs": np.stack([gt["img_node"], gt["pcd_node"]], 1), "pcd_nodes": nodes}
        return Correspondences(pixels.astype(np.float32), points.astype(np.float32), scores.astype(np.float32),
                               extras)


class RandomMatcher(Matcher):
    """Random pixels paired with random cloud points (a floor: it must never register).

    Params:
        count: correspondences per pair (default 1000). seed: sampling seed.
    """

    name = "random"
    description = "random pixels paired with random cloud points (RR must be 0)"
    Params = RandomParams

    def match(self, pair: Pair, target: Target | None = None) -> Correspondences:
        p = self.opts
        if len(pair.points) == 0:
            return Correspondences.empty()
        rng = np.random.default_rng([p.seed, pair.seed])
        n = p.count
        h, w = pair.image.shape[:2]
        pixels = np.stack([rng.uniform(0, w - 1, n), rng.uniform(0, h - 1, n)], 1)
        points = pair.points[rng.integers(0, len(pair.points), n)]
        return Correspondences(pixels.astype(np.float32), points.astype(np.float32),
                               rng.uniform(0, 1, n).astype(np.float32))
