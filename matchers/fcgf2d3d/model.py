"""FCGF-2D3D: fully convolutional per-pixel and per-point descriptors, no attention, no patches.

The 2D3D-MATR paper (Li et al., ICCV 2023, section 5) introduces FCGF-2D3D as the 2D-3D adaptation of
FCGF (Choy et al., ICCV 2019): one fully convolutional network per modality, trained with metric
learning on ground-truth pixel-point pairs, matched by mutual nearest neighbours in descriptor
space. Its networks are the ones 2D3D-MATR builds on, so here they are the project's own modules,
imported, not copied: the ResNet + FPN image backbone (:class:`~i2pbench_matchers.matr.image_backbone.ImageBackbone`)
and the KPConv-FPN point backbone (:class:`~i2pbench_matchers.matr.point_backbone.PointBackbone`), with
the finest maps as descriptors. What the paper fixes and what we chose:

- fixed: the backbones, descriptors at full image / input-cloud resolution, mutual nearest
  neighbours in descriptor space, correspondences to PnP-RANSAC;
- chosen: the widths. ``paper`` uses the 2D3D-MATR paper preset's backbones (image base 128,
  point base 64, 128-d descriptors, 480x640, every test point; 23,664,256 parameters, checked by
  a test); ``cpu`` keeps the teacher's cpu-preset input (240x320, 8,000 points) with widths 40
  (image) / 32 (point) and 64-d descriptors: 3,250,480 parameters against the teacher cpu
  preset's 3,116,160 (the teacher spends part of its share on the transformer; a baseline of the
  same size is the fair comparison);
- chosen: descriptors are L2-normalised; matching compares the pixels on the stride-2 grid of the
  model image (the teacher's fine-matching grid) with every point, and keeps the
  ``num_correspondences`` mutual pairs with the highest cosine (default 5,000, FCGF's usual
  sample size; a parameter).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F
from i2pbench_matchers.matr.image_branches import build_image_branch, check_image_branch
from i2pbench_matchers.matr.model import ModelConfigIO, choose_preset
from i2pbench_matchers.matr.point_backbone import PointBackbone


@dataclass(frozen=True)
class DenseConfig(ModelConfigIO):
    """Widths, input geometry and matching of a dense-descriptor baseline (FCGF-2D3D and the
    plug-ins built on it). Geometry fields mean what they mean in ``MATRConfig``."""

    image_init_dim: int = 128
    point_init_dim: int = 64
    descriptor_dim: int = 128
    kernel_size: int = 15
    base_radius_m: float = 0.0625
    base_sigma_m: float = 0.05
    grid_hw: tuple = (24, 32)            # image patches: only for the depth mask and the training targets
    image_hw: tuple = (480, 640)
    base_voxel_m: float = 0.025
    num_stages: int = 4
    max_points_train: int = 30000
    max_points_test: int = 0             # 0 = every point
    pixel_stride: int = 2                # matching compares the pixels of this grid of the model image
    num_correspondences: int = 5000      # mutual nearest neighbours kept, highest cosine first (0 = all)
    default_neighbor_limits: tuple = (49, 42, 39, 39)
    image_branch: str = "resnet-fpn"     # or a pretrained one (i2pbench_matchers.matr.image_branches)

    def __post_init__(self):
        check_image_branch(self.image_branch)


# the cpu preset of every dense baseline (FCGF-2D3D, P2-Net, Predator-2D3D): the teacher's cpu input
# size and widths that keep the parameter count comparable to the teacher's cpu preset
CPU_FIELDS = dict(image_init_dim=40, point_init_dim=32, descriptor_dim=64, image_hw=(240, 320),
                  max_points_train=8000, max_points_test=8000)
PRESETS = {
    "paper": DenseConfig(),
    "cpu": DenseConfig(**CPU_FIELDS),
}


def preset(name: str) -> DenseConfig:
    return choose_preset(PRESETS, name, "fcgf-2d3d")


class DenseDescriptorNet(nn.Module):
    """Image FPN + KPConv FPN, each ending in a ``descriptor_dim`` projection.

    ``forward(image, feats, points, neighbors, subsampling, upsampling, fine_stride)`` takes the
    inputs of :meth:`MATR.encode` (see :mod:`i2pbench_matchers.matr.inputs`) and returns
    ``img_feats_f`` (h * w / fine_stride^2, D) and ``pcd_feats_f`` (N0, D), L2-normalised, plus
    the coarsest maps ``img_map_c`` (1, 4 b, h/8, w/8) and ``pcd_feats_c`` (N3, 16 d) for the
    plug-ins that add heads on top.
    """

    def __init__(self, cfg: DenseConfig):
        super().__init__()
        self.cfg = cfg
        self.img_backbone = build_image_branch(cfg.image_branch, cfg.descriptor_dim, cfg.image_init_dim)
        self.pcd_backbone = PointBackbone(1, cfg.descriptor_dim, cfg.point_init_dim, cfg.kernel_size,
                                          cfg.base_radius_m, cfg.base_sigma_m)
        self.channels_last = False

    def set_channels_last(self, enabled: bool = True) -> None:
        """Channels-last image weights (the trainer calls this for ``--precision bf16``; see MATR)."""
        self.img_backbone.to(memory_format=torch.channels_last if enabled else torch.contiguous_format)
        self.channels_last = enabled

    def maps(self, image: torch.Tensor, feats: torch.Tensor, points: list, neighbors: list, subsampling: list,
             upsampling: list, fine_stride: int = 1) -> tuple[list, list]:
        """The two backbones' raw outputs, finest first (see ImageBackbone and PointBackbone)."""
        x = image[None, None]
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.img_backbone(x, fine_stride), self.pcd_backbone(feats, points, neighbors, subsampling, upsampling)

    def forward(self, image: torch.Tensor, feats: torch.Tensor, points: list, neighbors: list, subsampling: list,
                upsampling: list, fine_stride: int = 1) -> dict[str, torch.Tensor]:
        img_maps, pcd_maps = self.maps(image, feats, points, neighbors, subsampling, upsampling, fine_stride)
        return {"img_feats_f": F.normalize(img_maps[0][0].flatten(1).T, dim=1),
                "pcd_feats_f": F.normalize(pcd_maps[0], dim=1),
                "img_map_c": img_maps[3], "pcd_feats_c": pcd_maps[3]}
