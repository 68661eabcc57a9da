"""Mutual nearest neighbours in descriptor space between pixels and points (chunked, exact)."""

from __future__ import annotations

import numpy as np
import torch


def mutual_nearest(img_desc: torch.Tensor, pcd_desc: torch.Tensor, chunk: int = 4096
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pairs (i, j) where point j is pixel i's most similar point and pixel i is point j's.

    Args:
        img_desc: (P, D) and pcd_desc: (N, D) L2-normalised descriptors.
        chunk: pixels per similarity block, so memory stays (chunk, N) instead of (P, N).

    Returns:
        pixel indices (K,), point indices (K,) and cosine scores (K,), highest score first.
    """
    p, n = img_desc.shape[0], pcd_desc.shape[0]
    if p == 0 or n == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty, torch.zeros(0)
    row_best = torch.empty(p, dtype=torch.long)
    row_score = torch.empty(p)
    col_score = torch.full((n,), -float("inf"))
    col_best = torch.zeros(n, dtype=torch.long)
    for start in range(0, p, chunk):
        sim = img_desc[start:start + chunk] @ pcd_desc.T                    # (c, N)
        s, j = sim.max(1)
        row_best[start:start + len(s)], row_score[start:start + len(s)] = j, s
        cs, ci = sim.max(0)
        better = cs > col_score            # strict: the first (lowest) pixel index wins a tie, as argmax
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
