"""The ``predator-2d3d`` matcher plug-in: pixels and points by overlap x matchability score, then
mutual nearest neighbours between them (see :mod:`.model` for what the papers fix and what we chose).

Predator samples its correspondences with probability proportional to the score; we take the
``num_keypoints`` highest-scoring pixels and points instead, so a pair's result does not depend on
a draw (a parameter, as the count is).
"""

from __future__ import annotations

import torch
from i2pbench_matchers.fcgf2d3d.matcher import KeypointMatcher

from .model import PredatorConfig, PredatorNet, preset


class PredatorMatcher(KeypointMatcher):
    """Predator-2D3D (pure PyTorch): the ``num_keypoints`` pixels (stride-2 grid, patches with query
    depth as the teacher) and points of highest sigmoid(overlap) x sigmoid(matchability), mutual
    nearest neighbours between them by descriptor cosine, best first; ``num_correspondences``
    caps them (0 = all, the default).

    Params: checkpoint (required), num_keypoints, num_correspondences, max_points, depth_mask.
    """

    name = "predator-2d3d"
    description = "Predator-2D3D baseline: FCGF-2D3D + overlap attention, keypoints by overlap x matchability"
    checkpoint_format = "i2pbench-predator-2d3d-1"
    model_cls = PredatorNet
    config_cls = PredatorConfig
    example_preset = staticmethod(preset)

    def scores(self, out: dict):
        return (torch.sigmoid(out["img_overlap"]) * torch.sigmoid(out["img_match"]),
                torch.sigmoid(out["pcd_overlap"]) * torch.sigmoid(out["pcd_match"]))
