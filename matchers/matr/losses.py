"""2D3D-MATR training losses (docs/protocol.md section 6), computed outside ``forward``.

Coarse: a weighted circle loss on the distances between L2-normalised coarse features of all image
patches x all point patches. Fine: a circle loss on squared fine-feature distances between up to
256 sampled ground-truth pixel-point pairs. Both keep the reference's conventions: the logsumexp of a
row runs over every entry (masked ones add exp(0) terms) and rows / columns are averaged over those
with at least one positive and one negative.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .pose_loss import pose_loss


@dataclass(frozen=True)
class LossConfig:
    """Loss settings; defaults are the reference's (``config.py`` of the 7-Scenes experiment).

    ``coarse_negative_rule``: ``"reference"`` marks a patch pair negative when its *min* overlap is
    below 0.2 (the reference reads the min-overlap array twice: docs/protocol.md section 6, BUG);
    ``"fixed"`` uses the intended max overlap. ``pose_weight`` > 0 adds the differentiable-PnP pose
    term of :mod:`i2pbench_matchers.matr.pose_loss` (0 = off, the reference).
    """

    pos_margin: float = 0.1
    neg_margin: float = 1.4
    pos_optimal: float = 0.1
    neg_optimal: float = 1.4
    coarse_log_scale: float = 40.0
    coarse_pos_overlap: float = 0.3
    coarse_neg_overlap: float = 0.2
    coarse_negative_rule: str = "reference"
    coarse_weight: float = 1.0
    fine_log_scale: float = 24.0
    fine_pos_radius_3d_m: float = 0.0375
    fine_neg_radius_3d_m: float = 0.1
    fine_pos_radius_2d_px: float = 8.0      # at 480x640; divided by the input scale
    fine_neg_radius_2d_px: float = 12.0
    fine_max_correspondences: int = 256
    fine_weight: float = 1.0
    pose_weight: float = 0.0


def circle_loss(dists: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor, pos_margin: float, neg_margin: float,
                pos_optimal: float, neg_optimal: float, log_scale: float,
                pos_scales: torch.Tensor | None = None) -> torch.Tensor:
    """Circle loss over a (N, M) distance matrix with boolean positive / negative masks.

    Returns a scalar; NaN when no row and no column has both a positive and a negative (the caller
    decides what such a sample contributes).
    """
    row_ok = (pos.sum(-1) > 0) & (neg.sum(-1) > 0)
    col_ok = (pos.sum(-2) > 0) & (neg.sum(-2) > 0)
    pos_w = torch.clamp(dists - 1e5 * (~pos).float() - pos_optimal, min=0.0)
    if pos_scales is not None:
        pos_w = pos_w * pos_scales
    pos_w = pos_w.detach()
    neg_w = torch.clamp(neg_optimal - (dists + 1e5 * (~neg).float()), min=0.0).detach()
    lp = log_scale * (dists - pos_margin) * pos_w
    ln = log_scale * (neg_margin - dists) * neg_w
    row = F.softplus(torch.logsumexp(lp, -1) + torch.logsumexp(ln, -1)) / log_scale
    col = F.softplus(torch.logsumexp(lp, -2) + torch.logsumexp(ln, -2)) / log_scale
    return (row[row_ok].mean() + col[col_ok].mean()) / 2


def coarse_loss(img_feats_c: torch.Tensor, pcd_feats_c: torch.Tensor, gt: dict, cfg: LossConfig) -> torch.Tensor:
    """Args: img_feats_c (Ni, C), pcd_feats_c (Nc, C) L2-normalised; gt with node_img, node_pcd (G,) long
    and node_img_overlap, node_pcd_overlap (G,) (see inputs.training_targets)."""
    dists = torch.sqrt(torch.clamp(2.0 - 2.0 * img_feats_c @ pcd_feats_c.T, min=0.0) + 1e-8)
    o_min = torch.minimum(gt["node_img_overlap"], gt["node_pcd_overlap"])
    o_max = torch.maximum(gt["node_img_overlap"], gt["node_pcd_overlap"])
    idx = (gt["node_img"], gt["node_pcd"])
    min_ov = torch.zeros_like(dists).index_put_(idx, o_min)
    pos = min_ov > cfg.coarse_pos_overlap
    if cfg.coarse_negative_rule == "reference":
        neg_ov = min_ov
    elif cfg.coarse_negative_rule == "fixed":
        neg_ov = torch.zeros_like(dists).index_put_(idx, o_max)
    else:
        raise ValueError(f"coarse_negative_rule must be 'reference' or 'fixed', not {cfg.coarse_negative_rule!r}")
    neg = neg_ov < cfg.coarse_neg_overlap
    scales = torch.sqrt(min_ov * pos.float())
    return circle_loss(dists, pos, neg, cfg.pos_margin, cfg.neg_margin, cfg.pos_optimal, cfg.neg_optimal,
                       cfg.coarse_log_scale, scales)


def sample_fine_pairs(n: int, cfg: LossConfig, generator: torch.Generator) -> torch.Tensor:
    """Indices of the ground-truth pairs the fine loss uses: all when <= max, else a random subset."""
    if n <= cfg.fine_max_correspondences:
        return torch.arange(n)
    return torch.randperm(n, generator=generator)[: cfg.fine_max_correspondences]


def fine_pair_masks(img_pts, pcd_pts, img_rc, pcd_rc, cfg: LossConfig, scale: int = 1):
    """(M, M) positive / negative masks between sampled pixels and points: positive when closer than
    3.75 cm in 3D *and* 8 px in 2D, negative when farther than 10 cm *or* 12 px (2D radii / scale)."""
    d3 = torch.cdist(img_pts, pcd_pts)
    d2 = torch.cdist(img_rc, pcd_rc)
    pos = (d3 < cfg.fine_pos_radius_3d_m) & (d2 < cfg.fine_pos_radius_2d_px / scale)
    neg = (d3 > cfg.fine_neg_radius_3d_m) | (d2 > cfg.fine_neg_radius_2d_px / scale)
    return pos, neg


def sampled_fine_pairs(gt: dict, image_w: int, scale: int, cfg: LossConfig, generator: torch.Generator):
    """The ground-truth pairs a fine-level loss uses and their masks: pixel indices (M,) into the
    (h * w) image, point indices (M,), and the (M, M) positive / negative masks of
    :func:`fine_pair_masks` between every sampled pixel and every sampled point."""
    sel = sample_fine_pairs(len(gt["pcd_corr"]), cfg, generator).to(gt["pcd_corr"].device)
    rc = gt["img_corr_rc"][sel]
    pix_idx = rc[:, 0] * image_w + rc[:, 1]
    pcd_idx = gt["pcd_corr"][sel]
    t = gt["cam_from_cloud"]
    img_pts = gt["img_points"][pix_idx]
    pcd_pts = gt["points0"][pcd_idx] @ t[:3, :3].T + t[:3, 3]
    pos, neg = fine_pair_masks(img_pts, pcd_pts, rc.float(), gt["pcd_pixels"][pcd_idx], cfg, scale)
    return pix_idx, pcd_idx, pos, neg


def fine_loss(img_feats_f: torch.Tensor, pcd_feats_f: torch.Tensor, gt: dict, image_w: int, scale: int,
              cfg: LossConfig, generator: torch.Generator, pairs: tuple | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Circle loss on squared fine-feature distances of sampled ground-truth pairs.

    Args:
        img_feats_f (h*w, C), pcd_feats_f (N, C): L2-normalised fine features.
        gt: img_corr_rc (M, 2), pcd_corr (M,), img_points (h*w, 3), pcd_pixels (N, 2), cam_from_cloud (4, 4).
        scale: input down-scaling (2D radii are divided by it).

    Returns:
        (loss, recall): recall = fraction of sampled pixels whose nearest sampled point in feature
        space is a positive (the reference's ``f_recall``).

    ``pairs``: the draw of :func:`sampled_fine_pairs` when the caller made it already (a loss that
    adds terms on the same pairs); ``generator`` is then unused.
    """
    pix_idx, pcd_idx, pos, neg = pairs if pairs is not None else sampled_fine_pairs(gt, image_w, scale, cfg, generator)
    a, b = img_feats_f[pix_idx], pcd_feats_f[pcd_idx]
    fd = torch.clamp((a * a).sum(1, keepdim=True) - 2 * a @ b.T + (b * b).sum(1)[None], min=0.0)
    loss = circle_loss(fd, pos, neg, cfg.pos_margin, cfg.neg_margin, cfg.pos_optimal, cfg.neg_optimal,
                       cfg.fine_log_scale)
    with torch.no_grad():
        has = pos.any(1)
        nn = fd.argmin(1)
        recall = (pos[torch.arange(len(nn)), nn] & has).float().sum() / (has.float().sum() + 1e-12)
    return loss, recall


def teacher_loss(feats: dict, batch: dict, cfg: LossConfig, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Total = coarse_weight * coarse + fine_weight * fine (+ pose_weight * pose); every term returned.

    A term that is NaN (no anchor with both a positive and a negative) contributes 0 and is counted
    in ``skipped_terms``, so one degenerate sample never poisons the parameters.
    """
    gt = dict(batch["gt"], points0=batch["points"][0])
    c = coarse_loss(feats["img_feats_c"], feats["pcd_feats_c"], gt, cfg)
    f, recall = fine_loss(feats["img_feats_f"], feats["pcd_feats_f"], gt, batch["image"].shape[1], batch["scale"],
                          cfg, generator)
    skipped = 0
    terms = {}
    for name, value, w in (("coarse", c, cfg.coarse_weight), ("fine", f, cfg.fine_weight)):
        if not torch.isfinite(value):
            skipped += 1
            value = (feats["img_feats_c"].sum() + feats["pcd_feats_f"].sum()) * 0.0  # keeps the graph connected
        terms[name] = w * value
    total = terms["coarse"] + terms["fine"]
    if cfg.pose_weight > 0:
        sel = sample_fine_pairs(len(gt["pcd_corr"]), cfg, generator).to(gt["pcd_corr"].device)
        terms["pose"] = cfg.pose_weight * pose_loss(feats, gt, batch, sel)
        total = total + terms["pose"]
    return {"loss": total, **terms, "fine_recall": recall, "skipped_terms": torch.tensor(float(skipped))}
