"""Builders of tiny raw datasets in temp folders, from the shared format fixture."""

from __future__ import annotations

import shutil
from pathlib import Path

FIXTURE_FRAMES = (150, 160, 163, 170)


def copy_frame(src_seq: Path, src_index: int, dst_seq: Path, dst_index: int) -> None:
    dst_seq.mkdir(parents=True, exist_ok=True)
    for suffix in ("color.png", "depth.png", "pose.txt"):
        shutil.copyfile(src_seq / f"frame-{src_index:06d}.{suffix}", dst_seq / f"frame-{dst_index:06d}.{suffix}")


def fixture_sequence(fixture: Path, dst_seq: Path, indices) -> None:
    """Write frames ``indices`` into ``dst_seq``, cycling through the fixture's four frames."""
    src = fixture / "redkitchen" / "seq-01"
    for k, idx in enumerate(indices):
        copy_frame(src, FIXTURE_FRAMES[k % 4], dst_seq, idx)


def overfit_one_batch(task_cls, data: Path, steps: int, lr: float = 1e-3, params: dict | None = None
                      ) -> tuple[list[dict], object]:
    """Fit one fixed sample of a dense baseline's task (quarter-size model image, 2,000 points,
    the same loss draw every step; ``params`` adds task parameters) for ``steps`` Adam steps. Returns every step's loss terms
    (floats) and the model; asserts each step reaches every parameter."""
    import torch

    task = task_cls(data, "cpu", {"max_points_train": 2000, "image_hw": (120, 160)} | (params or {}))
    task.load_state(task.prepare_state())
    batch = task.sample(0, seed=5)
    torch.manual_seed(0)
    model = task.build_model()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    terms = []
    for _ in range(steps):
        out = task.loss(model(*task.forward_inputs(batch, "cpu")), batch, torch.Generator().manual_seed(1))
        opt.zero_grad()
        out["loss"].backward()
        missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
        assert not missing, missing
        opt.step()
        terms.append({k: float(v.detach()) for k, v in out.items()})
    return terms, model
