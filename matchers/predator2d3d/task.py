"""Training task of Predator-2D3D (``i2pbench train predator-2d3d``): the teacher's samples,
FCGF-2D3D's descriptor loss, Predator's overlap and matchability losses.

On the sampled ground-truth pixel-point pairs of the descriptor loss
(:func:`~i2pbench_matchers.matr.losses.sampled_fine_pairs`, up to ``max_correspondences``):

- descriptor: FCGF-2D3D's circle loss (:mod:`i2pbench_matchers.fcgf2d3d.task`);
- overlap: every pixel of the model image and every point is labelled 1 when the other modality
  has content within ``overlap_radius_m`` (3.75 cm, the protocol's overlap radius) under the
  ground-truth pose (a pixel: its back-projected depth has a cloud point that close; a point: a
  back-projected pixel lies that close), pixels without depth 0; class-balanced binary cross
  entropy (each class half the weight), as Predator balances its overlap loss;
- matchability: the sampled pixels and points that have a positive are labelled 1 when their most
  similar sampled counterpart (descriptors detached) is a positive, Predator's "saliency"
  label; class-balanced binary cross entropy.

``loss = descriptor + overlap_weight * overlap + w_m * matchability``, with ``w_m =
matchability_weight`` (1) once the descriptors are decent and 0 before. Predator's weights are 1
for all three terms, but its trainer adds the saliency (matchability) loss only while the
previous epoch's validation feature-match recall exceeds 0.3 ("we only add saliency loss when we
get decent point-wise features"): early on, the matchability labels (is the nearest descriptor a
positive) are noise, and their gradient would steer the shared backbones. Chosen: the gate reads
the sample's own ``fine_recall`` (> ``matchability_gate_recall``, 0.3), because the CPU runs skip
validation and a per-sample gate needs no state carried between steps or through checkpoints;
``matchability_gate_recall = 0`` keeps the term on from the first step. The term is computed and
logged either way, and ``matchability_on`` logs the gate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from i2pbench_matchers.fcgf2d3d.task import DescriptorLossConfig, FCGFTask
from i2pbench_matchers.matr.losses import fine_loss, sampled_fine_pairs
from scipy.spatial import cKDTree

from .matcher import PredatorMatcher
from .model import PredatorNet, preset


@dataclass(frozen=True)
class PredatorLossConfig(DescriptorLossConfig):
    overlap_weight: float = 1.0
    matchability_weight: float = 1.0
    overlap_radius_m: float = 0.0375
    matchability_gate_recall: float = 0.3   # the term counts once fine_recall exceeds this (0: always)


def overlap_labels(img_points: np.ndarray, cloud_cam: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(h * w,) and (N,) float labels: pixel i (``img_points`` (h * w, 3) back-projected, z = 0
    without depth) has a cloud point within ``radius_m``; point j (``cloud_cam`` (N, 3), camera
    frame) has a back-projected pixel within ``radius_m``."""
    valid = img_points[:, 2] > 0
    pix = np.zeros(len(img_points), np.float32)
    pts = np.zeros(len(cloud_cam), np.float32)
    if valid.any() and len(cloud_cam):
        d, _ = cKDTree(cloud_cam).query(img_points[valid], distance_upper_bound=radius_m)
        pix[np.flatnonzero(valid)] = np.isfinite(d)
        d, _ = cKDTree(img_points[valid]).query(cloud_cam, distance_upper_bound=radius_m)
        pts[:] = np.isfinite(d)
    return pix, pts


def balanced_bce(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Binary cross entropy with each present class weighted to half of the total."""
    pos = labels > 0.5
    w = torch.zeros_like(labels)
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    if n_pos:
        w[pos] = 0.5 / n_pos if n_neg else 1.0 / n_pos
    if n_neg:
        w[~pos] = 0.5 / n_neg if n_pos else 1.0 / n_neg
    return (F.binary_cross_entropy_with_logits(logits, labels, reduction="none") * w).sum()


def predator_loss(feats: dict, batch: dict, cfg: PredatorLossConfig, generator: torch.Generator) -> dict:
    """Each term, their weighted sum ``loss``, ``fine_recall`` and ``skipped_terms`` (1 when the
    sample had no usable descriptor pair: the descriptor and matchability terms are then 0)."""
    gt = dict(batch["gt"], points0=batch["points"][0])
    w = batch["image"].shape[1]
    fine_cfg = cfg.as_fine()
    pairs = sampled_fine_pairs(gt, w, batch["scale"], fine_cfg, generator)
    desc, recall = fine_loss(feats["img_feats_f"], feats["pcd_feats_f"], gt, w, batch["scale"], fine_cfg, generator,
                             pairs=pairs)
    zero = sum(v.sum() for v in feats.values()) * 0.0
    skipped = 0.0
    if not torch.isfinite(desc):
        desc, skipped = zero, 1.0
    t = gt["cam_from_cloud"].double().numpy()
    cloud_cam = gt["points0"].double().numpy() @ t[:3, :3].T + t[:3, 3]
    lp, lq = overlap_labels(gt["img_points"].double().numpy(), cloud_cam, cfg.overlap_radius_m)
    overlap = (balanced_bce(feats["img_overlap"], torch.from_numpy(lp))
               + balanced_bce(feats["pcd_overlap"], torch.from_numpy(lq))) / 2
    pix, pts, pos, _ = pairs
    has_row, has_col = pos.any(1), pos.any(0)
    if has_row.any() and has_col.any():
        with torch.no_grad():
            sim = feats["img_feats_f"][pix] @ feats["pcd_feats_f"][pts].T
            ok_row = pos[torch.arange(len(pix)), sim.argmax(1)].float()
            ok_col = pos[sim.argmax(0), torch.arange(len(pts))].float()
        match = (balanced_bce(feats["img_match"][pix][has_row], ok_row[has_row])
                 + balanced_bce(feats["pcd_match"][pts][has_col], ok_col[has_col])) / 2
    else:
        match = zero
    gate = cfg.matchability_gate_recall
    on = gate <= 0 or float(recall) > gate
    loss = desc + cfg.overlap_weight * overlap + (cfg.matchability_weight if on else 0.0) * match
    return {"loss": loss, "descriptor": desc, "overlap": overlap, "matchability": match, "fine_recall": recall,
            "matchability_on": torch.tensor(float(on)), "skipped_terms": torch.tensor(skipped)}


class PredatorTask(FCGFTask):
    """Predator-2D3D training on a prepared folder (FCGF-2D3D's samples and loop, Predator's model and losses)."""

    name = "predator-2d3d"
    preset_config = staticmethod(preset)
    loss_config_cls = PredatorLossConfig
    model_cls = PredatorNet
    matcher_cls = PredatorMatcher
    checkpoint_format = PredatorMatcher.checkpoint_format
    # runs saved before the gate existed trained with the matchability term always on
    legacy_config_values = {("loss", "matchability_gate_recall"): 0.0}

    def loss(self, feats: dict, batch: dict, generator) -> dict:
        return predator_loss(feats, batch, self.loss_cfg, generator)
