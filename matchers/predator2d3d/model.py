"""Predator-2D3D: FCGF-2D3D's networks with Predator's overlap-attention bottleneck and scores.

The 2D3D-MATR paper (Li et al., ICCV 2023, section 5) adapts Predator (Huang et al., CVPR 2021) to
image-to-point-cloud registration as a second baseline: FCGF-2D3D's two fully convolutional
networks, exchanging information at their bottleneck with self- and cross-attention (Predator's
overlap-attention module), each pixel and point predicting an overlap score (does it see the
other modality's content) and a matchability score (would it be matched correctly), and the
correspondences sampled by those scores. What the papers fix and what we chose:

- fixed: the encoders and decoders are FCGF-2D3D's (the project's ResNet + FPN image backbone and
  KPConv-FPN point backbone, :class:`~i2pbench_matchers.fcgf2d3d.model.DenseDescriptorNet`);
  attention between the two coarsest maps; per-pixel and per-point overlap and matchability
  scores with their losses (:mod:`.task`); sampling by score at inference (:mod:`.matcher`);
- chosen: the bottleneck is the teacher's fusion transformer
  (:class:`~i2pbench_matchers.matr.fusion.CrossModalFusionModule`, Fourier position embeddings,
  post-LN blocks) with blocks self, cross, self (Predator: GNN, cross-attention, GNN; the
  self-attention stands in for the GNN), on the image's coarsest map resized to the teacher's
  24x32 grid and the point cloud's coarsest level; its output is resized back and added to both
  coarsest maps (a residual; Predator concatenates the overlap scores and cross-attended
  features instead), and the decoders run on the updated maps;
- chosen: the scores are two linear heads on the decoders' output descriptors (before their L2
  normalisation), read through a sigmoid; Predator outputs them as two extra channels of its last
  layer, a linear map of the layer before it (here the score losses also reach the descriptor
  projection);
- chosen: widths. ``paper``: FCGF-2D3D's paper backbones with a 256-wide, 4-head bottleneck;
  ``cpu``: its cpu backbones (240x320, 8,000 points) with a 64-wide, 4-head bottleneck
  (parameter counts checked by a test).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F
from i2pbench_matchers.fcgf2d3d.model import CPU_FIELDS, DenseConfig, DenseDescriptorNet
from i2pbench_matchers.matr.fusion import CrossModalFusionModule
from i2pbench_matchers.matr.model import choose_preset


@dataclass(frozen=True)
class PredatorConfig(DenseConfig):
    """FCGF-2D3D's configuration plus the bottleneck and the score-based sampling."""

    bottleneck_dim: int = 256
    bottleneck_heads: int = 4
    bottleneck_blocks: tuple = ("self", "cross", "self")
    num_keypoints: int = 5000            # pixels and points kept per side by overlap x matchability
    num_correspondences: int = 0         # every mutual pair of the kept keypoints


PRESETS = {
    "paper": PredatorConfig(),
    "cpu": PredatorConfig(**CPU_FIELDS, bottleneck_dim=64),
}


def preset(name: str) -> PredatorConfig:
    return choose_preset(PRESETS, name, "predator-2d3d")


class PredatorNet(DenseDescriptorNet):
    """``forward`` returns FCGF-2D3D's ``img_feats_f`` / ``pcd_feats_f`` and the score logits
    ``img_overlap``, ``img_match`` (h * w / fine_stride^2,) and ``pcd_overlap``, ``pcd_match`` (N0,)."""

    def __init__(self, cfg: PredatorConfig):
        super().__init__(cfg)
        img_c, pcd_c = 4 * cfg.image_init_dim, 16 * cfg.point_init_dim    # the coarsest maps' widths
        self.bottleneck = CrossModalFusionModule(img_c, pcd_c, cfg.bottleneck_dim, cfg.bottleneck_dim,
                                                 cfg.bottleneck_heads, tuple(cfg.bottleneck_blocks))
        self.img_back = nn.Linear(cfg.bottleneck_dim, img_c)
        self.pcd_back = nn.Linear(cfg.bottleneck_dim, pcd_c)
        self.img_heads = nn.Linear(cfg.descriptor_dim, 2)     # overlap, matchability logits
        self.pcd_heads = nn.Linear(cfg.descriptor_dim, 2)

    def attend(self, s4: torch.Tensor, f4: torch.Tensor, p3: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The bottleneck: (1, C, h, w) coarsest image map, (N3, C') coarsest point features and
        their (N3, 3) points -> both maps plus the attention's update."""
        gh, gw = self.cfg.grid_hw
        tokens = F.interpolate(s4, size=(gh, gw), mode="bilinear", align_corners=True)[0].flatten(1).T
        hh, ww = torch.meshgrid(torch.linspace(0, 1, gh, device=s4.device), torch.linspace(0, 1, gw, device=s4.device),
                                indexing="ij")
        pixels = torch.stack([hh, ww], -1).reshape(-1, 2)
        img_tok, pcd_tok = self.bottleneck(tokens[None], pixels[None], f4[None], p3[None])
        img_up = self.img_back(img_tok[0]).T.reshape(1, -1, gh, gw)
        img_up = F.interpolate(img_up, size=s4.shape[2:], mode="bilinear", align_corners=True)
        return s4 + img_up, f4 + self.pcd_back(pcd_tok[0])

    def forward(self, image, feats, points, neighbors, subsampling, upsampling, fine_stride: int = 1):
        x = image[None, None]
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        img_enc = self.img_backbone.encode(x)
        pcd_enc = self.pcd_backbone.encode(feats, points, neighbors, subsampling)
        img_enc[3], pcd_enc[3] = self.attend(img_enc[3], pcd_enc[3], points[3])
        img_fine = self.img_backbone.decode(img_enc, x.shape[2:], fine_stride)[0][0].flatten(1).T   # (h*w, D)
        pcd_fine = self.pcd_backbone.decode(pcd_enc, points, upsampling)[0]                           # (N0, D)
        img_s, pcd_s = self.img_heads(img_fine), self.pcd_heads(pcd_fine)
        return {"img_feats_f": F.normalize(img_fine, dim=1), "pcd_feats_f": F.normalize(pcd_fine, dim=1),
                "img_overlap": img_s[:, 0], "img_match": img_s[:, 1],
                "pcd_overlap": pcd_s[:, 0], "pcd_match": pcd_s[:, 1]}
