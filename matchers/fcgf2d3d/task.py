"""Training task of FCGF-2D3D (``i2pbench train fcgf-2d3d``), run by :class:`i2pbench.training.Trainer`.

Samples are the teacher's (:class:`~i2pbench_matchers.matr.train_teacher.TeacherTask`): the same
subsampling, augmentation (docs/protocol.md section 3), optional photometric jitter, neighbour-limit
calibration and pixel-point ground truth, so a baseline and the teacher trained on one folder see
the same data. The loss is metric learning on ground-truth pixel-point pairs.

Loss choice: FCGF's hardest-contrastive loss or a circle loss. We use the circle loss, the one the
2D3D-MATR paper trains its own fine level with, computed by the teacher's fine loss
(:func:`~i2pbench_matchers.matr.losses.fine_loss`): up to ``max_correspondences`` ground-truth pairs
per sample (default 256), positives within 3.75 cm in 3D and 8 px in 2D, negatives beyond 10 cm or
12 px, margins 0.1 / 1.4, log scale 24, on squared descriptor distances. Every other sampled pixel
and point is a negative candidate, so the descriptors are trained against the whole image and
cloud, which is what a detector-free global matcher needs (the teacher's fine loss only has to
separate within matched patches, but its draw is the same). Params (``--param k=v``): any
:class:`~.model.DenseConfig` field, any :class:`DescriptorLossConfig` field, ``photometric``.
"""

from __future__ import annotations

from dataclasses import dataclass

from i2pbench_matchers.matr.losses import LossConfig, fine_loss
from i2pbench_matchers.matr.train_teacher import TeacherTask

from .matcher import FCGFMatcher, load_dense_checkpoint
from .model import DenseDescriptorNet, preset


@dataclass(frozen=True)
class DescriptorLossConfig:
    """Circle loss on ground-truth pixel-point pairs (defaults: 2D3D-MATR's fine level)."""

    pos_margin: float = 0.1
    neg_margin: float = 1.4
    pos_optimal: float = 0.1
    neg_optimal: float = 1.4
    log_scale: float = 24.0
    pos_radius_3d_m: float = 0.0375
    neg_radius_3d_m: float = 0.1
    pos_radius_2d_px: float = 8.0       # at 480x640; divided by the input scale
    neg_radius_2d_px: float = 12.0
    max_correspondences: int = 256

    def as_fine(self) -> LossConfig:
        """The teacher's loss settings whose fine term is this loss."""
        return LossConfig(pos_margin=self.pos_margin, neg_margin=self.neg_margin, pos_optimal=self.pos_optimal,
                          neg_optimal=self.neg_optimal, fine_log_scale=self.log_scale,
                          fine_pos_radius_3d_m=self.pos_radius_3d_m, fine_neg_radius_3d_m=self.neg_radius_3d_m,
                          fine_pos_radius_2d_px=self.pos_radius_2d_px, fine_neg_radius_2d_px=self.neg_radius_2d_px,
                          fine_max_correspondences=self.max_correspondences)


def descriptor_loss(feats: dict, batch: dict, cfg: DescriptorLossConfig, generator) -> dict:
    """``loss`` (the circle loss; 0 with the graph kept when no anchor has a positive and a
    negative, counted in ``skipped_terms``), ``descriptor`` and ``fine_recall``."""
    import torch

    gt = dict(batch["gt"], points0=batch["points"][0])
    loss, recall = fine_loss(feats["img_feats_f"], feats["pcd_feats_f"], gt, batch["image"].shape[1], batch["scale"],
                             cfg.as_fine(), generator)
    skipped = 0.0
    if not torch.isfinite(loss):
        skipped = 1.0
        loss = (feats["img_feats_f"].sum() + feats["pcd_feats_f"].sum()) * 0.0
    return {"loss": loss, "descriptor": loss, "fine_recall": recall, "skipped_terms": torch.tensor(skipped)}


class FCGFTask(TeacherTask):
    """FCGF-2D3D training on a prepared folder (the teacher's samples, the descriptor loss)."""

    name = "fcgf-2d3d"
    preset_config = staticmethod(preset)
    loss_config_cls = DescriptorLossConfig
    model_cls = DenseDescriptorNet
    matcher_cls = FCGFMatcher
    checkpoint_format = FCGFMatcher.checkpoint_format

    def load_init(self):
        return load_dense_checkpoint(self.init, self.model_cls, type(self.cfg), self.checkpoint_format)

    def loss(self, feats: dict, batch: dict, generator) -> dict:
        return descriptor_loss(feats, batch, self.loss_cfg, generator)
