"""The ``p2-net`` matcher plug-in: keypoints by detection score on both sides, then mutual nearest
neighbours between them (see :mod:`.model` for what the paper fixes and what we chose)."""

from __future__ import annotations

from i2pbench_matchers.fcgf2d3d.matcher import KeypointMatcher

from .model import P2Net, P2NetConfig, preset


class P2NetMatcher(KeypointMatcher):
    """P2-Net (pure PyTorch): the ``num_keypoints`` highest-scoring pixels (stride-2 grid, patches
    with query depth as the teacher) and points, mutual nearest neighbours between them by
    descriptor cosine, best first; ``num_correspondences`` caps them (0 = all, the default).

    Params: checkpoint (required), num_keypoints, num_correspondences, max_points, depth_mask.
    """

    name = "p2-net"
    description = "P2-Net baseline: joint pixel / point description and detection, keypoints by score (pure PyTorch)"
    checkpoint_format = "i2pbench-p2-net-1"
    model_cls = P2Net
    config_cls = P2NetConfig
    example_preset = staticmethod(preset)

    def scores(self, out: dict):
        return out["img_scores"], out["pcd_scores"]
