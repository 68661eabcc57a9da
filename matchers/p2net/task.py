"""Training task of P2-Net (``i2pbench train p2-net``): the teacher's samples, P2-Net's two losses.

For the sampled ground-truth pixel-point pairs c = (i, j) (up to ``max_correspondences``, the
teacher's fine-level draw: :func:`~i2pbench_matchers.matr.losses.sampled_fine_pairs`) with cosine
similarities S (M x M) of their unit descriptors and distances d = sqrt(2 - 2 S):

- circle-guided descriptor loss: a circle loss on the pairs. ``descriptor_form = "distance"`` (the
  default, our choice) is FCGF-2D3D's, the 2D3D-MATR fine loss on squared descriptor distances
  (margins 0.1 / 1.4, scale 24); ``"similarity"`` is P2-Net's own parametrisation: for each pair,
  softplus of ``-gamma a_p (s_p - (1 - m))`` plus ``logsumexp(gamma a_n (s_n - m))`` over its
  negatives, / gamma, with ``a_p = max(1 + m - s_p, 0)``, ``a_n = max(s_n + m, 0)`` (detached),
  gamma = 10, m = 0.2, row-wise and column-wise averaged. We default to the distance form because
  the similarity form, trained from random weights with the detector loss beside it, settles in
  the collapsed state where every pixel has one descriptor and every point another at cosine 0.5
  (overfitting one batch, the loss stops at that state's value, (4.2 + ln 256) / 10 = 0.97 with
  256 pairs, and recall stays at chance): there its gradient on each pixel's descriptor cancels
  over the pixel's positive and negatives, and the detector loss is 0;
- batch-hard detector loss: ``(d_pos - d_hardest_negative)`` of each pair (row and column hardest
  negatives averaged) weighted by the product of the pixel's and the point's detection scores,
  normalised by the weights' sum: detection is pushed up where a pair is distinctive (its
  positive closer than its hardest negative) and down where it is not.

Negatives are the sampled pixels and points farther than 10 cm in 3D or 12 px in 2D (the
teacher's fine-level rule); P2-Net's code uses a safe radius of the same kind. Loss weights: the
sum of the two, as P2-Net trains them; ``detector_weight`` scales the second.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from i2pbench_matchers.fcgf2d3d.task import DescriptorLossConfig, FCGFTask
from i2pbench_matchers.matr.losses import fine_loss, sampled_fine_pairs

from .matcher import P2NetMatcher
from .model import P2Net, preset


@dataclass(frozen=True)
class P2NetLossConfig(DescriptorLossConfig):
    """The pair sampling of :class:`DescriptorLossConfig` (radii, ``max_correspondences``) and P2-Net's losses."""

    descriptor_form: str = "distance"   # "distance" (FCGF-2D3D's circle loss) or "similarity" (P2-Net's)
    circle_scale: float = 10.0          # gamma of the similarity form
    circle_margin: float = 0.2          # m of the similarity form
    detector_weight: float = 1.0

    def __post_init__(self):
        if self.descriptor_form not in ("distance", "similarity"):
            raise ValueError(f"descriptor_form must be 'distance' or 'similarity', got {self.descriptor_form!r}")


def _circle_similarity(sim: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor, gamma: float, m: float, dim: int):
    """Per-anchor circle loss along ``dim`` (-1: rows, -2: columns), positives being the diagonal."""
    s_p = sim.diagonal()
    lse_p = -gamma * (s_p - (1 - m)) * torch.clamp(1 + m - s_p, min=0).detach()
    logits_n = gamma * (sim - m) * torch.clamp(sim + m, min=0).detach()
    lse_n = torch.logsumexp(logits_n.masked_fill(~neg, -1e4), dim=dim)
    return F.softplus(lse_p + lse_n) / gamma


def p2net_loss(feats: dict, batch: dict, cfg: P2NetLossConfig, generator: torch.Generator) -> dict:
    """``loss`` = descriptor + detector_weight * detector; each term returned, plus ``fine_recall``
    (share of sampled pixels whose most similar sampled point is a positive)."""
    gt = dict(batch["gt"], points0=batch["points"][0])
    pairs = sampled_fine_pairs(gt, batch["image"].shape[1], batch["scale"], cfg.as_fine(), generator)
    pix, pts, pos, neg = pairs
    a, b = feats["img_feats_f"][pix], feats["pcd_feats_f"][pts]
    sim = a @ b.T
    has_neg_row, has_neg_col = neg.any(1), neg.any(0)
    ok = has_neg_row & has_neg_col
    if len(pix) < 2 or not bool(ok.any()):
        zero = (feats["img_feats_f"].sum() + feats["pcd_feats_f"].sum() + feats["img_scores"].sum()
                + feats["pcd_scores"].sum()) * 0.0
        return {"loss": zero, "descriptor": zero, "detector": zero, "fine_recall": torch.tensor(0.0),
                "skipped_terms": torch.tensor(1.0)}
    if cfg.descriptor_form == "similarity":
        rows = _circle_similarity(sim, pos, neg, cfg.circle_scale, cfg.circle_margin, -1)
        cols = _circle_similarity(sim, pos, neg, cfg.circle_scale, cfg.circle_margin, -2)
        desc = ((rows + cols) / 2)[ok].mean()
    else:
        desc, _ = fine_loss(feats["img_feats_f"], feats["pcd_feats_f"], gt, batch["image"].shape[1], batch["scale"],
                            cfg.as_fine(), generator, pairs=pairs)
    d = torch.sqrt(torch.clamp(2.0 - 2.0 * sim, min=0.0) + 1e-12)
    far = torch.full_like(d, 1e5)
    hard_row = torch.where(neg, d, far).amin(1)
    hard_col = torch.where(neg, d, far).amin(0)
    margin = d.diagonal() - (hard_row + hard_col) / 2
    w = feats["img_scores"][pix] * feats["pcd_scores"][pts]
    det = (margin * w)[ok].sum() / (w[ok].sum() + 1e-6)
    with torch.no_grad():
        has = pos.any(1)
        best = sim.argmax(1)
        recall = (pos[torch.arange(len(best)), best] & has).float().sum() / (has.float().sum() + 1e-12)
    return {"loss": desc + cfg.detector_weight * det, "descriptor": desc, "detector": det, "fine_recall": recall,
            "skipped_terms": torch.tensor(0.0)}


class P2NetTask(FCGFTask):
    """P2-Net training on a prepared folder (FCGF-2D3D's samples and loop, P2-Net's model and loss)."""

    name = "p2-net"
    preset_config = staticmethod(preset)
    loss_config_cls = P2NetLossConfig
    model_cls = P2Net
    matcher_cls = P2NetMatcher
    checkpoint_format = P2NetMatcher.checkpoint_format

    def loss(self, feats: dict, batch: dict, generator) -> dict:
        return p2net_loss(feats, batch, self.loss_cfg, generator)
