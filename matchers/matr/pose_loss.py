"""The teacher's optional pose term (LossConfig.pose_weight, 0 = off as in the reference).

On the fine loss's sampled ground-truth pairs: each sampled pixel is softly assigned to the
sampled points by a softmax over its fine-feature similarities (temperature 0.1); its candidate is
the most similar point and its weight that point's probability. The weighted PnP of
:mod:`i2pbench_matchers.weighted_pnp` (DLT + 10 Gauss-Newton steps, float64) then gives a pose
whose clipped rotation + translation error is the loss; gradients reach the features through
the weights.
"""

from __future__ import annotations

import torch

from ..weighted_pnp import pose_loss_value, weighted_pnp
from .losses import sample_fine_pairs

TEMPERATURE = 0.1


def pose_loss(feats: dict, gt: dict, batch: dict, generator: torch.Generator, cfg) -> torch.Tensor:
    sel = sample_fine_pairs(len(gt["pcd_corr"]), cfg, generator).to(gt["pcd_corr"].device)
    rc = gt["img_corr_rc"][sel]
    w_img = batch["image"].shape[1]
    a = feats["img_feats_f"][rc[:, 0] * w_img + rc[:, 1]]
    pcd_idx = gt["pcd_corr"][sel]
    b = feats["pcd_feats_f"][pcd_idx]
    prob = torch.softmax(a @ b.T / TEMPERATURE, dim=1)
    weight, best = prob.max(1)
    pts = gt["points0"][pcd_idx[best]].double()
    pix = rc[:, [1, 0]].double()
    k = gt["intrinsics"].double()
    r, t = weighted_pnp(pts, pix, k, weight.double())
    cam = gt["cam_from_cloud"].double()
    return pose_loss_value(r, t, cam[:3, :3], cam[:3, 3]).to(a.dtype)
