"""The ``fcgf-2d3d`` matcher plug-in and the checkpoint I/O of dense-descriptor baselines.

:class:`DenseMatcher` holds what every dense-descriptor baseline does at inference (load a
checkpoint strictly and weights-only, subsample the cloud as in training, build the graph pyramid,
describe, pick pixels and points, report full-resolution pixels); a baseline names its model, its
configuration and how it picks correspondences (:meth:`DenseMatcher.select`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from i2pbench_matchers.matr.inputs import MATRInput, build_input

from i2pbench.files import load_torch_file
from i2pbench.loader import random_subset
from i2pbench.matcher import Matcher
from i2pbench.types import Correspondences, Pair

from .matching import grid_pixels, mutual_among_keypoints, mutual_nearest
from .model import DenseConfig, DenseDescriptorNet, preset


@dataclass(frozen=True)
class DenseParams:
    """``--param`` names shared by the dense-descriptor baselines."""

    checkpoint: str | None = field(default=None, metadata={"help": "a checkpoint of `i2pbench train` for this matcher"})
    num_correspondences: int | None = field(default=None, metadata={"help": "correspondences to PnP (default: the "
                                                                             "checkpoint's; 0 = every mutual pair)"})
    max_points: int | None = field(default=None, metadata={"help": "cloud subsample (default: max_points_test)"})
    depth_mask: bool = field(default=True, metadata={"help": "drop pixels of image patches without query depth "
                                                            "(as the teacher does)"})

    def __post_init__(self):
        if self.num_correspondences is not None and self.num_correspondences < 0:
            raise ValueError(f"num_correspondences must be >= 0, got {self.num_correspondences}")


@dataclass(frozen=True)
class KeypointParams(DenseParams):
    """``--param`` names of the keypoint baselines (P2-Net, Predator-2D3D): the dense baselines'
    plus ``num_keypoints``."""

    num_keypoints: int | None = field(default=None, metadata={"help": "pixels and points kept by score "
                                                                       "(default: the checkpoint's, 5,000)"})

    def __post_init__(self):
        super().__post_init__()
        if self.num_keypoints is not None and self.num_keypoints < 1:
            raise ValueError(f"num_keypoints must be >= 1, got {self.num_keypoints}")


def load_dense_checkpoint(path, model_cls, config_cls, expected_format: str, device: str = "cpu"):
    """(model in eval mode, checkpoint dict); weights-only and ``strict=True``. Refuses a checkpoint
    of another matcher (its ``format``) with a message naming the file."""
    try:
        ckpt = load_torch_file(path, device)
    except (FileNotFoundError, IsADirectoryError) as exc:
        raise ValueError(str(exc)) from None
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        raise ValueError(f"{path}: not an i2pbench checkpoint (needs 'model' and 'config')")
    if ckpt.get("format") != expected_format:
        raise ValueError(f"{path}: a {ckpt.get('format')!r} checkpoint, this matcher reads {expected_format!r}")
    try:
        cfg = config_cls.from_dict(ckpt["config"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: bad config: {exc}") from None
    model = model_cls(cfg)
    try:
        model.load_state_dict(ckpt["model"], strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path}: state dict does not fit its configuration: {exc}") from exc
    return model.to(device).eval(), ckpt


class DenseMatcher(Matcher):
    """Inference of a dense-descriptor baseline; subclasses set the class attributes below."""

    uses_query_depth = True      # only to drop pixels of image patches without depth, as the teacher
    Params = DenseParams
    model_cls: ClassVar[type] = DenseDescriptorNet
    config_cls: ClassVar[type] = DenseConfig
    checkpoint_format: ClassVar[str] = ""
    example_preset: ClassVar = staticmethod(preset)

    @classmethod
    def from_model(cls, model, neighbor_limits, device: str = "cpu", **params) -> "DenseMatcher":
        """A set-up matcher around an in-memory model (validation during training)."""
        m = cls(**params)
        m.device, m.model, m.neighbor_limits = device, model, [int(v) for v in neighbor_limits]
        return m

    def setup(self, device: str = "cpu") -> "DenseMatcher":
        self.device = device
        if not self.opts.checkpoint:
            raise ValueError(f"{self.name} needs --checkpoint PATH (made by `i2pbench train {self.name}`)")
        self.model, ckpt = load_dense_checkpoint(self.opts.checkpoint, self.model_cls, self.config_cls,
                                                 self.checkpoint_format, device)
        limits = ckpt.get("neighbor_limits") or self.model.cfg.default_neighbor_limits
        self.neighbor_limits = [int(v) for v in limits]
        return self

    @classmethod
    def example_params(cls, workdir) -> dict:
        """A random-weight ``cpu``-preset checkpoint for the conformance tests."""
        path = Path(workdir) / f"{cls.name}-random-cpu.pt"
        if not path.is_file():
            torch.manual_seed(0)
            cfg = cls.example_preset("cpu")
            torch.save({"format": cls.checkpoint_format, "config": cfg.to_dict(), "model": cls.model_cls(cfg).state_dict(),
                        "neighbor_limits": list(cfg.default_neighbor_limits)}, path)
        return {"checkpoint": str(path)}

    @property
    def num_correspondences(self) -> int:
        k = self.opts.num_correspondences
        return int(self.model.cfg.num_correspondences if k is None else k)

    @torch.no_grad()
    def describe(self, inp: MATRInput) -> dict[str, torch.Tensor]:
        b = inp.to_torch(self.device)
        return self.model(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"],
                          self.model.cfg.pixel_stride)

    def select(self, out: dict, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(grid-pixel positions into ``pixels``, point indices, scores) to report, best first.
        FCGF-2D3D: mutual nearest neighbours over the candidate pixels, top ``num_correspondences``."""
        i, j, s = mutual_nearest(out["img_feats_f"][pixels].cpu(), out["pcd_feats_f"].cpu())
        k = self.num_correspondences
        return (i[:k], j[:k], s[:k]) if k else (i, j, s)

    def match(self, pair: Pair) -> Correspondences:
        if len(pair.points) == 0:
            return Correspondences.empty()
        p = self.opts
        if p.depth_mask and pair.depth is None:
            raise ValueError("depth_mask needs the query depth; the harness gives it to matchers with uses_query_depth")
        cfg = self.model.cfg
        max_points = cfg.max_points_test if p.max_points is None else p.max_points
        pts = random_subset(pair.points, int(max_points), pair.seed)
        inp = build_input(pair.image, pts, pair.intrinsics, cfg.input_config(), self.neighbor_limits,
                          depth=pair.depth if p.depth_mask else None)
        out = self.describe(inp)
        h, w = inp.image.shape
        st = cfg.pixel_stride
        gh, gw = cfg.grid_hw
        valid = inp.img_node_mask[: gh * gw] if p.depth_mask else None
        cand = torch.as_tensor(grid_pixels(h, w, st, valid, cfg.grid_hw))
        gi, pj, score = self.select(out, cand)
        g = cand[gi].numpy()
        wg = len(range(0, w, st))
        rows, cols = (g // wg) * st, (g % wg) * st
        s = inp.scale
        xy = np.stack([cols, rows], 1).astype(np.float64) * s + (s - 1) / 2.0   # model pixel -> full resolution
        pj = pj.numpy()
        return Correspondences(xy.astype(np.float32), pts[pj], score.numpy().astype(np.float32))


class KeypointMatcher(DenseMatcher):
    """A dense baseline that keeps the ``num_keypoints`` best-scoring pixels (stride-2 grid, patches
    with query depth) and points, then mutual nearest neighbours between them by descriptor
    cosine, best first; ``num_correspondences`` caps them (0 = all). Subclasses give the scores."""

    Params = KeypointParams

    def scores(self, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(per-pixel scores over the model's pixel grid, per-point scores)."""
        raise NotImplementedError

    def select(self, out: dict, pixels: torch.Tensor):
        k = int(self.model.cfg.num_keypoints if self.opts.num_keypoints is None else self.opts.num_keypoints)
        img_score, pcd_score = self.scores(out)
        gi, pj, s = mutual_among_keypoints(out["img_feats_f"][pixels].cpu(), out["pcd_feats_f"].cpu(),
                                           img_score[pixels].cpu(), pcd_score.cpu(), k)
        n = self.num_correspondences
        return (gi[:n], pj[:n], s[:n]) if n else (gi, pj, s)


class FCGFMatcher(DenseMatcher):
    """FCGF-2D3D (see :mod:`.model`): per-pixel and per-point descriptors, mutual nearest
    neighbours, the ``num_correspondences`` best by cosine to PnP.

    Params:
        checkpoint: an ``i2pbench train fcgf-2d3d`` checkpoint (required).
        num_correspondences: pairs to PnP (default: the checkpoint's config, 5,000; 0 = all mutual).
        max_points: cloud subsample (default: the config's ``max_points_test``).
        depth_mask: drop the pixels of image patches that have no query depth (default true, as
            the teacher does; the reference teacher reads the depth for nothing else).
    """

    name = "fcgf-2d3d"
    description = "FCGF-2D3D baseline: dense pixel / point descriptors, mutual nearest neighbours (pure PyTorch)"
    checkpoint_format = "i2pbench-fcgf-2d3d-1"
