"""P2-Net: joint description and detection of pixels and points (Wang et al., ICCV 2021).

P2-Net describes every pixel and every point in one shared space, as FCGF-2D3D does, and adds a
detection score per pixel and per point computed from the raw (not yet normalised) descriptor
maps; keypoints are the highest-scoring pixels and points, matched by mutual nearest neighbours.
The networks are FCGF-2D3D's (:class:`~i2pbench_matchers.fcgf2d3d.model.DenseDescriptorNet`: the
project's ResNet + FPN image backbone and KPConv-FPN point backbone), so the baselines differ only
in what the paper adds. What the paper fixes and what we chose:

- fixed: the detection score is a peakiness score of the descriptor map (ASL-Feat's, as P2-Net's
  released code computes it): with the map divided by its maximum, ``alpha = softplus(x - local
  mean of x)`` over a 3x3 window (pixels) or the radius neighbours of the input level (points),
  ``beta = softplus(x - mean of x over channels)``, score = the channel maximum of alpha * beta;
- fixed: the losses, see :mod:`.task`;
- chosen: P2-Net's own networks (its 2D ResNet variant with the "ultra-wide reception" and its
  KPConv FCNN) are not reproduced; both baselines use the 2D3D-MATR paper's backbones at the same
  widths, so ``paper`` and ``cpu`` are FCGF-2D3D's presets (23,664,256 and 3,250,480 parameters:
  the score has none). The map is divided by its maximum at test time too (P2-Net's code only does
  so in training), so keypoints are picked by the score that was trained.
- chosen: ``num_keypoints`` = 5,000 pixels (of the stride-2 grid, patches with depth only, as the
  teacher) and 5,000 points, then mutual nearest neighbours between them, all of them to PnP
  (``num_correspondences`` 0); both are parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from i2pbench_matchers.fcgf2d3d.model import CPU_FIELDS, DenseConfig, DenseDescriptorNet
from i2pbench_matchers.matr.model import choose_preset


@dataclass(frozen=True)
class P2NetConfig(DenseConfig):
    """FCGF-2D3D's configuration plus the keypoints kept per side."""

    num_keypoints: int = 5000
    num_correspondences: int = 0         # every mutual pair of the keypoints


PRESETS = {
    "paper": P2NetConfig(),
    "cpu": P2NetConfig(**CPU_FIELDS),
}


def preset(name: str) -> P2NetConfig:
    return choose_preset(PRESETS, name, "p2-net")


def _peakiness(x: torch.Tensor, local_mean: torch.Tensor, channel_dim: int) -> torch.Tensor:
    alpha = F.softplus(x - local_mean)
    beta = F.softplus(x - x.mean(channel_dim, keepdim=True))
    return (alpha * beta).amax(channel_dim)


def image_scores(raw: torch.Tensor) -> torch.Tensor:
    """(1, D, h, w) raw descriptor map -> (h * w,) detection scores (> 0)."""
    x = raw / raw.detach().abs().amax().clamp(min=1e-6)
    local = F.avg_pool2d(F.pad(x, [1, 1, 1, 1], mode="reflect"), 3, stride=1)
    return _peakiness(x, local, 1)[0].flatten()


def point_scores(raw: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    """(N, D) raw point descriptors and the (N, K) radius-neighbour table of the input level
    (padded with N) -> (N,) detection scores (> 0)."""
    x = raw / raw.detach().abs().amax().clamp(min=1e-6)
    n = len(x)
    valid = (neighbors < n).unsqueeze(-1).to(x.dtype)
    padded = torch.cat([x, torch.zeros_like(x[:1])], 0)
    local = (padded[neighbors] * valid).sum(1) / valid.sum(1).clamp(min=1.0)
    return _peakiness(x, local, 1)


class P2Net(DenseDescriptorNet):
    """FCGF-2D3D's networks plus the detection scores: ``forward`` returns its descriptors and
    ``img_scores`` (h * w / fine_stride^2,) and ``pcd_scores`` (N0,)."""

    def forward(self, image, feats, points, neighbors, subsampling, upsampling, fine_stride: int = 1):
        img_maps, pcd_maps = self.maps(image, feats, points, neighbors, subsampling, upsampling, fine_stride)
        return {"img_feats_f": F.normalize(img_maps[0][0].flatten(1).T, dim=1),
                "pcd_feats_f": F.normalize(pcd_maps[0], dim=1),
                "img_scores": image_scores(img_maps[0]), "pcd_scores": point_scores(pcd_maps[0], neighbors[0])}
