"""The ``teacher`` matcher plug-in: 2D3D-MATR inference through the harness, and checkpoint I/O.

Checkpoints written by ``i2pbench train teacher`` hold ``model`` (state dict), ``config``
(MATRConfig fields), ``neighbor_limits``, ``optimizer``, ``scheduler``, ``step``, ``epoch`` and the
seeds. An official 2D3D-MATR checkpoint (``torch.load(path)["model"]``, nothing else) loads too: its
configuration is the ``preset`` parameter (default ``paper``) and its neighbour limits the preset's
``default_neighbor_limits`` unless ``neighbor_limits`` is given. Loading is always ``strict=True``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from i2pbench.files import load_torch_file
from i2pbench.loader import random_subset
from i2pbench.matcher import Matcher
from i2pbench.types import Correspondences, Pair

from .inputs import MATRInput, build_input
from .matching import coarse_matching, fine_matching, image_patch_pixels
from .model import MATR, MATRConfig, preset

CHECKPOINT_FORMAT = "i2pbench-teacher-1"


@dataclass(frozen=True)
class TeacherParams:
    """The teacher plug-in's ``--param`` names (see :class:`TeacherMatcher`)."""

    checkpoint: str | None = field(default=None, metadata={"help": "i2pbench or official 2D3D-MATR checkpoint"})
    preset: str = field(default="paper", metadata={"help": "configuration of an official checkpoint (paper, "
                                                           "paper-rgbdv2)"})
    neighbor_limits: tuple[int, ...] | None = field(default=None, metadata={"help": "a,b,c,d override"})
    coarse_k: int | None = field(default=None, metadata={"help": "coarse mutual top-k (default: the config's)"})
    coarse_threshold: float | None = field(default=None, metadata={"help": "coarse similarity threshold"})
    fine_k: int | None = field(default=None, metadata={"help": "fine mutual top-k"})
    fine_threshold: float | None = field(default=None, metadata={"help": "fine similarity threshold"})
    max_points: int | None = field(default=None, metadata={"help": "cloud subsample (default: max_points_test)"})
    fine_stride: int = field(default=2, metadata={"help": "fine matching on every Nth pixel of the model image: "
                                                         "2 (reference) or 1 (every pixel)"})
    depth_mask: bool = field(default=True, metadata={"help": "drop image patches without query depth (reference)"})
    precision: str = field(default="fp32", metadata={"help": "fp32 (reference) or bf16 image backbone"})

    def __post_init__(self):
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"precision must be fp32 or bf16, got {self.precision!r}")
        if self.fine_stride not in (1, 2):
            raise ValueError(f"fine_stride must be 1 or 2, got {self.fine_stride!r}")


def load_checkpoint(path, preset_name: str = "paper", device: str = "cpu") -> tuple[MATR, dict]:
    """(model in eval mode, checkpoint dict) from an i2pbench or an official 2D3D-MATR checkpoint."""
    try:
        ckpt = load_torch_file(path, device)   # weights-only: a checkpoint never runs code
    except (FileNotFoundError, IsADirectoryError) as exc:
        raise ValueError(str(exc)) from None
    if isinstance(ckpt, dict) and "model" not in ckpt and ckpt and all(torch.is_tensor(v) for v in ckpt.values()):
        ckpt = {"model": ckpt}   # a bare state dict (e.g. the reference fixture's state_dict.pt)
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise ValueError(f"{path}: no 'model' state dict in the checkpoint")
    cfg = MATRConfig.from_dict(ckpt["config"]) if "config" in ckpt else preset(preset_name)
    model = MATR(cfg)
    try:
        model.load_state_dict(ckpt["model"], strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path}: state dict does not fit the {'stored' if 'config' in ckpt else preset_name!r} "
                         f"configuration: {exc}") from exc
    return model.to(device).eval(), ckpt


@torch.no_grad()
def match_input(model: MATR, inp: MATRInput, device: str = "cpu", coarse_k: int | None = None,
                coarse_threshold: float | None = None, fine_k: int | None = None,
                fine_threshold: float | None = None, image_precision: str = "fp32",
                fine_stride: int = 2) -> dict[str, np.ndarray]:
    """Coarse-to-fine matching of one prepared input (docs/protocol.md section 6); ``image_precision``
    as in :meth:`MATR.encode` (``bf16`` is an opt-in approximation, not the reference).
    ``fine_stride``: the patch pixels fine matching compares, every second row and column (2, the
    reference) or every pixel (1: four times the candidates, a grid twice as fine; not the reference).

    Returns:
        ``pixels_xy`` (K, 2) full-resolution (x, y), ``point_indices`` (K,) into ``inp.points[0]``,
        ``scores`` (K,) cosine, ``patch_pairs`` (P, 2) (global image node, point node) and
        ``pcd_nodes`` (Nc, 3).
    """
    cfg = model.cfg
    b = inp.to_torch(device)
    h, w = inp.image.shape
    # patches sample every second pixel, so the fine map is only needed there (exact, faster)
    stride = fine_stride if h % fine_stride == 0 and w % fine_stride == 0 else 1
    f = model.encode(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"], stride,
                     image_precision)
    pick = lambda v, default: default if v is None else v  # noqa: E731  (0 is a valid threshold)
    img_node, pcd_node, _ = coarse_matching(f["img_feats_c"], f["pcd_feats_c"], b["img_node_mask"], b["pcd_node_mask"],
                                            pick(coarse_k, cfg.coarse_k), pick(coarse_threshold, cfg.coarse_threshold),
                                            cfg.coarse_num_correspondences)
    gh, gw = cfg.grid_hw
    sizes = [(gh >> i) * (gw >> i) for i in range(3)]
    offsets = [0, sizes[0], sizes[0] + sizes[1]]
    levels = torch.bucketize(img_node, torch.tensor(offsets[1:], device=img_node.device), right=True)
    wf = w // stride   # fine-map width; pixel (r, c) of the image is entry (r / s) * wf + c / s
    pix = [((p // w) // stride * wf + (p % w) // stride).to(device)
           for p in image_patch_pixels(h, w, cfg.grid_hw, stride=stride)]
    img_idx, pcd_idx, scores = fine_matching(f["img_feats_f"], f["pcd_feats_f"], img_node, pcd_node, levels, offsets,
                                             pix, b["pcd_knn_indices"], b["pcd_knn_mask"], pick(fine_k, cfg.fine_k),
                                             pick(fine_threshold, cfg.fine_threshold))
    img_idx, pcd_idx = img_idx.cpu().numpy(), pcd_idx.cpu().numpy()
    img_idx = (img_idx // wf) * stride * w + (img_idx % wf) * stride   # back to full model-resolution pixels
    s = inp.scale
    xy = np.stack([img_idx % w, img_idx // w], 1).astype(np.float64) * s + (s - 1) / 2.0
    return {"pixels_xy": xy.astype(np.float32), "point_indices": pcd_idx, "scores": scores.cpu().numpy(),
            "patch_pairs": torch.stack([img_node, pcd_node], 1).cpu().numpy(), "pcd_nodes": inp.points[-1]}


class TeacherMatcher(Matcher):
    """2D3D-MATR (the teacher), pure PyTorch.

    Params:
        checkpoint: an ``i2pbench train teacher`` checkpoint or an official 2D3D-MATR one (required).
        preset: configuration of an official checkpoint (``paper``, ``paper-rgbdv2``; default paper).
        neighbor_limits: ``a,b,c,d`` override (default: the checkpoint's, else the preset's).
        coarse_k, coarse_threshold, fine_k, fine_threshold: override the configuration's.
        max_points: cloud subsample for the model (default: the configuration's ``max_points_test``).
        fine_stride: 2 (default, the reference: fine matching on every second row and column of the
            model image) or 1 (every pixel; for the ``cpu`` preset's half-resolution image that is the
            reference's 2-pixel grid at 480x640 instead of a 4-pixel one). Not the reference's.
        depth_mask: mask image patches without query depth, as the reference (default true).
        precision: ``fp32`` (default: the reference's arithmetic) or ``bf16``: image backbone in
            bfloat16 autocast, several times faster on CPUs with AMX; an approximation (see
            docs/benchmarks.md for its effect), recorded in run.json like every param.

    The reference reads the query depth at inference only to drop image patches that have no
    depth pixel; the harness therefore gives this matcher the depth (``uses_query_depth``) and
    records it in run.json. ``depth_mask=false`` runs it without.
    """

    name = "teacher"
    description = "2D3D-MATR (pure PyTorch), from an i2pbench or official checkpoint"
    uses_query_depth = True
    Params = TeacherParams

    @classmethod
    def from_model(cls, model: MATR, neighbor_limits, device: str = "cpu", **params) -> "TeacherMatcher":
        """A set-up matcher around an in-memory model (validation during training)."""
        m = cls(**params)
        m.device, m.model, m.neighbor_limits = device, model, [int(v) for v in neighbor_limits]
        m._read_run_params()
        return m

    def setup(self, device: str = "cpu") -> "TeacherMatcher":
        self.device = device
        p = self.opts
        if not p.checkpoint:
            raise ValueError("the teacher needs --checkpoint PATH (an i2pbench or official 2D3D-MATR checkpoint)")
        self.model, ckpt = load_checkpoint(p.checkpoint, p.preset, device)
        limits = p.neighbor_limits or ckpt.get("neighbor_limits") or self.model.cfg.default_neighbor_limits
        self.neighbor_limits = [int(v) for v in limits]
        if len(self.neighbor_limits) != self.model.cfg.num_stages:
            raise ValueError(f"neighbor_limits needs {self.model.cfg.num_stages} values, got {self.neighbor_limits}")
        self._read_run_params()
        return self

    def _read_run_params(self) -> None:
        """The per-pair options both set-ups share (the model must be in place)."""
        p = self.opts
        self.max_points = int(self.model.cfg.max_points_test if p.max_points is None else p.max_points)
        self.depth_mask = p.depth_mask
        self.precision = p.precision
        self.fine_stride = p.fine_stride

    @classmethod
    def example_params(cls, workdir) -> dict:
        """A random-weight ``cpu``-preset checkpoint (conformance tests); s > 0.5 so it matches."""
        from pathlib import Path

        path = Path(workdir) / f"{cls.name}-random-cpu.pt"
        if not path.is_file():
            torch.manual_seed(0)
            cfg = preset("cpu")
            torch.save({"format": CHECKPOINT_FORMAT, "config": cfg.to_dict(), "model": MATR(cfg).state_dict(),
                        "neighbor_limits": list(cfg.default_neighbor_limits)}, path)
        return {"checkpoint": str(path), "fine_threshold": 0.5}

    def match(self, pair: Pair) -> Correspondences:
        if len(pair.points) == 0:
            return Correspondences.empty()
        if self.depth_mask and pair.depth is None:
            raise ValueError("depth_mask needs the query depth; the harness gives it to matchers with uses_query_depth")
        pts = random_subset(pair.points, self.max_points, pair.seed)
        inp = build_input(pair.image, pts, pair.intrinsics, self.model.cfg.input_config(), self.neighbor_limits,
                          depth=pair.depth if self.depth_mask else None)
        p = self.opts
        opt = {k: getattr(p, k) for k in ("coarse_k", "coarse_threshold", "fine_k", "fine_threshold")
               if getattr(p, k) is not None}
        out = match_input(self.model, inp, self.device, **opt, image_precision=self.precision,
                          fine_stride=self.fine_stride)
        return Correspondences(out["pixels_xy"], pts[out["point_indices"]], out["scores"],
                               {"patch_pairs": out["patch_pairs"], "pcd_nodes": out["pcd_nodes"]})
