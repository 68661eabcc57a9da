"""Mutual nearest neighbours in descriptor space between pixels and points (chunked, exact)."""

from __future__ import annotations

import numpy as np
import torch


def _column_best(sim: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per column of ``sim`` (c, N): the maximum and the first row attaining it, as
    ``sim.max(0)`` returns them. ``max(0)`` with indices takes the strided reduction path (4x
    slower than this on a 4096 x 8000 block, one thread); ``amax`` and a masked ``amax`` over
    descending row weights stay on the fast path and give the same rows, ties included."""
    best = sim.amax(0)
    c = sim.shape[0]
    weight = torch.arange(c, 0, -1, dtype=torch.int32)[:, None]           # row r -> c - r
    first = c - torch.where(sim == best, weight, torch.zeros((), dtype=torch.int32)).amax(0)
    return best, first.long()


def mutual_nearest(img_desc: torch.Tensor, pcd_desc: torch.Tensor, chunk: int = 512
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pairs (i, j) where point j is pixel i's most similar point and pixel i is point j's
    (the first index wins a tie on either side, as ``argmax``).

    Args:
        img_desc: (P, D) and pcd_desc: (N, D) L2-normalised, finite descriptors.
        chunk: pixels per similarity block, so memory stays (chunk, N) instead of (P, N)
            (512 keeps a block near the L3 cache for N ~ 8,000 points: faster than 4,096).

    Returns:
        pixel indices (K,), point indices (K,) and cosine scores (K,), highest score first.

    Raises:
        ValueError: a non-finite descriptor (a broken model), which no nearest neighbour can rank.
    """
    p, n = img_desc.shape[0], pcd_desc.shape[0]
    if p == 0 or n == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty, torch.zeros(0)
    if not (torch.isfinite(img_desc).all() and torch.isfinite(pcd_desc).all()):
        raise ValueError("mutual_nearest: non-finite descriptors (NaN or inf in the model's output)")
    row_best = torch.empty(p, dtype=torch.long)
    row_score = torch.empty(p, dtype=img_desc.dtype)
    col_score = torch.full((n,), -float("inf"), dtype=img_desc.dtype)
    col_best = torch.zeros(n, dtype=torch.long)
    pcd_t = pcd_desc.T.contiguous()
    for start in range(0, p, chunk):
        sim = img_desc[start:start + chunk] @ pcd_t                         # (c, N)
        s, j = sim.max(1)
        row_best[start:start + len(s)], row_score[start:start + len(s)] = j, s
        cs, ci = _column_best(sim)
        better = cs > col_score            # strict: an earlier block keeps a tie, as argmax
        col_score = torch.where(better, cs, col_score)
        col_best = torch.where(better, ci + start, col_best)
    pixels = torch.arange(p)
    mutual = col_best[row_best] == pixels
    i, j, s = pixels[mutual], row_best[mutual], row_score[mutual]
    order = torch.argsort(s, descending=True, stable=True)
    return i[order], j[order], s[order]


def grid_pixels(h: int, w: int, stride: int, valid_patch: np.ndarray | None, grid_hw: tuple[int, int]) -> np.ndarray:
    """Row-major indices into the stride grid of an (h, w) model image, (h / stride) * (w / stride)
    entries, of the pixels whose level-0 image patch is valid (all when ``valid_patch`` is None).

    ``valid_patch``: (gh * gw,) bool, the first level of :func:`~i2pbench_matchers.matr.inputs.image_node_masks`.
    """
    rows = np.arange(0, h, stride)
    cols = np.arange(0, w, stride)
    idx = np.arange(len(rows) * len(cols))
    if valid_patch is None:
        return idx
    gh, gw = grid_hw
    patch = (rows[:, None] // (h // gh)) * gw + cols[None, :] // (w // gw)
    return idx[np.asarray(valid_patch, bool)[patch.reshape(-1)]]


def mutual_among_keypoints(img_desc: torch.Tensor, pcd_desc: torch.Tensor, img_scores: torch.Tensor,
                           pcd_scores: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``k`` highest-scoring pixels and points (ties by index), then :func:`mutual_nearest`
    between them; returns pixel and point indices into the inputs and cosines, best first
    (the keypoint baselines, P2-Net and Predator-2D3D, differ only in their scores)."""
    kp_pix = torch.argsort(img_scores, descending=True, stable=True)[:k]
    kp_pts = torch.argsort(pcd_scores, descending=True, stable=True)[:k]
    i, j, s = mutual_nearest(img_desc[kp_pix], pcd_desc[kp_pts])
    return kp_pix[i], kp_pts[j], s
