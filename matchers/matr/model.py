"""The 2D3D-MATR teacher: module container with the reference's names, presets and the feature path.

``MATR.encode`` computes every feature the matching (:mod:`.matching`) and the losses
(:mod:`.losses`) consume, equal to the reference (tests/test_matr_*). Presets:

- ``paper``: the published 7-Scenes model (31 M parameters, 480x640, coarse k 3 / 0.75, fine k 1);
  ``paper-rgbdv2`` the RGB-D Scenes V2 one (coarse k 5 / 0.85, fine k 2). Official checkpoints
  load into either with ``strict=True``.
- ``fixture``: the small-width model of the reference fixture (tests/conftest.py: MATR_FIXTURE).
- ``cpu``: our CPU preset, trainable in minutes on 2 cores: 240x320 input (the image is
  down-scaled by 2, see :mod:`.inputs`) with the same 24x32 coarse grid, so image patches cover
  the same 20x20 full-resolution pixels and patch indices equal the harness's; fixture widths;
  at most 8,000 points in training and at test (the matcher subsamples, seeded per pair, so
  that train and test clouds have the same density for KPConv).
- ``cpu-xfeat``: ``cpu`` with XFeat's pretrained image trunk (frozen) and a trainable adapter in
  place of the from-scratch ResNet-FPN (:mod:`.image_branches`); everything else unchanged.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, fields

import torch
import torch.nn as nn
import torch.nn.functional as F

from .fusion import CrossModalFusionModule
from .image_backbone import FeaturePyramid
from .image_branches import build_image_branch, check_image_branch
from .point_backbone import PointBackbone


class ModelConfigIO:
    """What a model configuration dataclass shares (the teacher's and the dense baselines'): its
    input geometry for the data pipeline and the plain-JSON form checkpoints store."""

    def input_config(self):
        from .inputs import InputConfig

        return InputConfig(image_hw=tuple(self.image_hw), grid_hw=tuple(self.grid_hw), num_stages=self.num_stages,
                           base_voxel_m=self.base_voxel_m, base_radius_m=self.base_radius_m)

    # fields added after checkpoints were shipped: stored only when not at this value, so older
    # checkpoints and runs (which predate the field and mean this value) compare equal
    OMIT_AT_DEFAULT = {"image_branch": "resnet-fpn"}

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()
                if self.OMIT_AT_DEFAULT.get(k, object()) != v}

    @classmethod
    def from_dict(cls, d: dict):
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@dataclass(frozen=True)
class MATRConfig(ModelConfigIO):
    """Widths and geometry. ``paper`` is the published model (31 M parameters); ``fixture`` the
    small-width model of the reference fixture (tests/conftest.py: MATR_FIXTURE)."""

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
    image_hw: tuple = (480, 640)
    base_voxel_m: float = 0.025
    num_stages: int = 4
    coarse_k: int = 3
    coarse_threshold: float = 0.75
    coarse_num_correspondences: int = 96
    fine_k: int = 1
    fine_threshold: float = 0.75
    max_points_train: int = 30000
    max_points_test: int = 0            # 0 = every point (the reference at 7-Scenes test)
    # used when a checkpoint carries no calibrated limits (official checkpoints): our calibration,
    # i2pbench_matchers.matr.pyramid.calibrate_neighbor_limits over the 7scenes-mini train clouds; overridable
    # per run with --param neighbor_limits=a,b,c,d
    default_neighbor_limits: tuple = (49, 42, 39, 39)
    image_branch: str = "resnet-fpn"    # see .image_branches (``xfeat``: pretrained, frozen)

    def __post_init__(self):
        check_image_branch(self.image_branch)


_SMALL = dict(image_init_dim=32, image_out_dim=32, point_init_dim=32, point_out_dim=32, hidden_dim=64)
PRESETS = {
    "paper": MATRConfig(),
    "paper-rgbdv2": MATRConfig(coarse_k=5, coarse_threshold=0.85, fine_k=2),
    "fixture": MATRConfig(**_SMALL),
    "cpu": MATRConfig(**_SMALL, image_hw=(240, 320), max_points_train=8000, max_points_test=8000),
    "cpu-xfeat": MATRConfig(**_SMALL, image_hw=(240, 320), max_points_train=8000, max_points_test=8000,
                            image_branch="xfeat"),
}


def choose_preset(presets: dict, name: str, matcher: str):
    """``presets[name]``, or a KeyError naming the matcher and its presets (every model's ``preset``)."""
    if name not in presets:
        raise KeyError(f"unknown {matcher} preset {name!r} (presets: {', '.join(presets)})")
    return presets[name]


def preset(name: str) -> MATRConfig:
    return choose_preset(PRESETS, name, "teacher")


class MATR(nn.Module):
    # what encode() returns that training-time add-ons (TeaMatch) may read; the teacher imports none of them
    OUTPUTS = ("img_feats_f", "pcd_feats_f", "img_feats_c", "pcd_feats_c")

    def __init__(self, cfg: MATRConfig = PRESETS["paper"]):
        super().__init__()
        self.cfg = cfg
        self.img_backbone = build_image_branch(cfg.image_branch, cfg.image_out_dim, cfg.image_init_dim)
        self.pcd_backbone = PointBackbone(1, cfg.point_out_dim, cfg.point_init_dim, cfg.kernel_size,
                                          cfg.base_radius_m, cfg.base_sigma_m)
        self.transformer = CrossModalFusionModule(4 * cfg.image_init_dim, 16 * cfg.point_init_dim, cfg.hidden_dim,
                                                  cfg.hidden_dim, cfg.num_heads, cfg.blocks)
        self.img_pyramid = FeaturePyramid(cfg.hidden_dim)
        self.channels_last = False

    def set_channels_last(self, enabled: bool = True) -> None:
        """Lay the image backbone's weights and input out channels-last. Training with
        ``--precision bf16`` calls this: oneDNN's bfloat16 convolutions (and their backward) run
        in that layout without re-laying-out every input (the inference bf16 path does the same).
        Values are the same; only strides change. Measured step times: reports/teacher_cpu.md."""
        fmt = torch.channels_last if enabled else torch.contiguous_format
        self.img_backbone.to(memory_format=fmt)
        self.channels_last = enabled

    def forward(self, *inputs) -> dict[str, torch.Tensor]:
        """Same as :meth:`encode` (so DistributedDataParallel, which hooks ``forward``, can wrap it)."""
        return self.encode(*inputs)

    def image_maps(self, image: torch.Tensor, fine_stride: int, precision: str) -> list[torch.Tensor]:
        """The image backbone's four float32 maps for an (H, W) image (see ``ImageBackbone.forward``),
        in float32 arithmetic (``fp32``, the reference) or with bfloat16 convolutions (``bf16``)."""
        if precision == "fp32":
            x = image[None, None]
            if self.channels_last:  # explicit: a 1-channel input is ambiguous about its layout
                x = x.contiguous(memory_format=torch.channels_last)
            return self.img_backbone(x, fine_stride)
        if precision != "bf16":
            raise ValueError(f"image_precision must be fp32 or bf16, got {precision!r}")
        # oneDNN's bf16 convolutions are fastest with channels-last input *and* weights (else every
        # call re-lays-out its input); GroupNorm stays float32 under autocast, so only the
        # convolutions round to bfloat16
        x = image[None, None].contiguous(memory_format=torch.channels_last)
        with torch.autocast(image.device.type, dtype=torch.bfloat16):
            maps = self._channels_last_image_backbone()(x, fine_stride)
        return [m.float().contiguous() for m in maps]

    def _channels_last_image_backbone(self) -> nn.Module:
        """A channels-last copy of the image backbone, rebuilt whenever a weight changes. Kept in a
        tuple so it is not a submodule (no state-dict keys, the float32 path is untouched)."""
        key = tuple((p.data_ptr(), p._version, p.device) for p in self.img_backbone.parameters())
        cached = getattr(self, "_cl_backbone", None)
        if cached is None or cached[0] != key:
            twin = copy.deepcopy(self.img_backbone).to(memory_format=torch.channels_last)
            self._cl_backbone = (key, twin)
        return self._cl_backbone[1]

    def encode(self, image: torch.Tensor, feats: torch.Tensor, points: list, neighbors: list, subsampling: list,
               upsampling: list, fine_stride: int = 1, image_precision: str = "fp32") -> dict[str, torch.Tensor]:
        """Features of one pair.

        Args:
            image: (H, W) mean-subtracted gray image. feats: (N0, 1) point features (ones).
            points, neighbors, subsampling, upsampling: the graph pyramid (matr.pyramid).
            fine_stride: 2 = fine image features only at even rows / columns (inference; exact there).
            image_precision: ``fp32`` (default, the reference's arithmetic) or ``bf16``: the image
                backbone's convolutions in bfloat16 autocast, channels-last (an approximation offered
                for speed on CPUs with AMX / bf16 units; its maps are returned as float32).

        Returns:
            ``img_feats_f`` (H*W, Cf) and ``pcd_feats_f`` (N0, Cf) L2-normalised fine features,
            ``img_feats_c`` (1008, C) and ``pcd_feats_c`` (N3, C) L2-normalised coarse features
            (image nodes level by level, row-major), plus the raw maps for inspection.
        """
        gh, gw = self.cfg.grid_hw
        img_maps = self.image_maps(image, fine_stride, image_precision)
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
