"""The 2D3D-MATR teacher: module container with the reference's names, presets and the feature path.

Matching (coarse mutual top-k, fine mutual top-k) and training come in the next step; this module
already computes every feature the matching consumes, equal to the reference (tests/test_matr_*).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .fusion import CrossModalFusionModule
from .image_backbone import FeaturePyramid, ImageBackbone
from .point_backbone import PointBackbone


@dataclass(frozen=True)
class MATRConfig:
    """Widths and geometry. ``paper`` is the published model (31 M parameters); ``fixture`` the
    small-width model of shared/fixtures/matr-reference."""

    image_init_dim: int = 128
    image_out_dim: int = 128
    point_init_dim: int = 64
    point_out_dim: int = 128
    hidden_dim: int = 256
    num_heads: int = 4
    blocks: tuple = ("self", "cross") * 3
    kernel_size: int = 15
    base_radius_m: float = 0.0625
    base_sigma_m: float = 0.05
    grid_hw: tuple = (24, 32)


PRESETS = {
    "paper": MATRConfig(),
    "fixture": MATRConfig(image_init_dim=32, image_out_dim=32, point_init_dim=32, point_out_dim=32, hidden_dim=64),
}


class MATR(nn.Module):
    def __init__(self, cfg: MATRConfig = PRESETS["paper"]):
        super().__init__()
        self.cfg = cfg
        self.img_backbone = ImageBackbone(1, cfg.image_out_dim, cfg.image_init_dim)
        self.pcd_backbone = PointBackbone(1, cfg.point_out_dim, cfg.point_init_dim, cfg.kernel_size,
                                          cfg.base_radius_m, cfg.base_sigma_m)
        self.transformer = CrossModalFusionModule(4 * cfg.image_init_dim, 16 * cfg.point_init_dim, cfg.hidden_dim,
                                                  cfg.hidden_dim, cfg.num_heads, cfg.blocks)
        self.img_pyramid = FeaturePyramid(cfg.hidden_dim)

    def encode(self, image: torch.Tensor, feats: torch.Tensor, points: list, neighbors: list, subsampling: list,
               upsampling: list) -> dict[str, torch.Tensor]:
        """Features of one pair.

        Args:
            image: (H, W) mean-subtracted gray image. feats: (N0, 1) point features (ones).
            points, neighbors, subsampling, upsampling: the graph pyramid (i2pbench.pyramid).

        Returns:
            ``img_feats_f`` (H*W, Cf) and ``pcd_feats_f`` (N0, Cf) L2-normalised fine features,
            ``img_feats_c`` (1008, C) and ``pcd_feats_c`` (N3, C) L2-normalised coarse features
            (image nodes level by level, row-major), plus the raw maps for inspection.
        """
        gh, gw = self.cfg.grid_hw
        img_maps = self.img_backbone(image[None, None])
        pcd_maps = self.pcd_backbone(feats, points, neighbors, subsampling, upsampling)
        tokens = F.interpolate(img_maps[3], size=(gh, gw), mode="bilinear", align_corners=True)[0].flatten(1).T
        hh, ww = torch.meshgrid(torch.linspace(0, 1, gh, device=image.device),
                                torch.linspace(0, 1, gw, device=image.device), indexing="ij")
        pixels = torch.stack([hh, ww], -1).reshape(-1, 2)
        img_tok, pcd_tok = self.transformer(tokens[None], pixels[None], pcd_maps[3][None], points[3][None])
        levels = self.img_pyramid(img_tok[0].T.reshape(1, -1, gh, gw))
        img_c = torch.cat([lv[0].flatten(1).T for lv in levels], 0)
        return {
            "img_feats_f": F.normalize(img_maps[0][0].flatten(1).T, dim=1),
            "pcd_feats_f": F.normalize(pcd_maps[0], dim=1),
            "img_feats_c": F.normalize(img_c, dim=1),
            "pcd_feats_c": F.normalize(pcd_tok[0], dim=1),
            "img_pyramid_cat": img_c, "tr_out_pcd": pcd_tok[0],
        }
