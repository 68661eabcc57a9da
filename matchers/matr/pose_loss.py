"""The teacher's optional pose term (LossConfig.pose_weight, 0 = off as in the reference).

On a sample of ground-truth pixel-point pairs (``sel``: drawn by the caller exactly as the fine
loss draws its own, a second draw from the same generator): each sampled pixel is softly assigned
to the sampled points by a softmax over its fine-feature similarities (temperature 0.1); its candidate is
the most similar point and its weight that point's probability. The weighted PnP of
:mod:`i2pbench_matchers.weighted_pnp` (DLT + 10 Gauss-Newton steps, float64) then gives a pose
whose clipped rotation + translation error is the loss; gradients reach the features through
the weights.
"""

from __future__ import annotations

import torch

from ..weighted_pnp import pose_loss_value, weighted_pnp

TEMPERATURE = 0.1


def pose_loss(feats: dict, gt: dict, batch: dict, sel: torch.Tensor) -> torch.Tensor:
    """Pose error of the weighted PnP on the ``sel`` indices of ``gt['pcd_corr']`` (a scalar)."""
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
