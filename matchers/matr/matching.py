"""Coarse and fine matching of 2D3D-MATR at inference (the reference's selection rules)."""

from __future__ import annotations

import torch


def _mutual_topk(score: torch.Tensor, k: int, largest: bool) -> torch.Tensor:
    """(B, N, M) bool: entries in the top-k of their row and of their column."""
    b, n, m = score.shape
    row = torch.zeros_like(score, dtype=torch.bool)
    row.scatter_(2, score.topk(min(k, m), dim=2, largest=largest)[1], True)
    col = torch.zeros_like(score, dtype=torch.bool)
    col.scatter_(1, score.topk(min(k, n), dim=1, largest=largest)[1], True)
    return row & col


def coarse_matching(img_feats_c, pcd_feats_c, img_masks, pcd_masks, k: int = 3, threshold: float = 0.75,
                    num_correspondences: int = 96, eps: float = 1e-8):
    """Mutual top-k patch pairs on the feature distance sqrt(2 - 2 cos + eps) over valid patches;
    pairs with distance <= threshold, or the ``num_correspondences`` closest mutual pairs when fewer pass.

    Args:
        img_feats_c (Ni, C), pcd_feats_c (Np, C): L2-normalised coarse features. img_masks (Ni,), pcd_masks (Np,) bool.

    Returns:
        img_node (P,), pcd_node (P,) long (unmasked numbering) and distances (P,).
    """
    img_valid = torch.nonzero(img_masks, as_tuple=True)[0]
    pcd_valid = torch.nonzero(pcd_masks, as_tuple=True)[0]
    a, b = img_feats_c[img_valid], pcd_feats_c[pcd_valid]
    dist = torch.sqrt(torch.clamp(2.0 - 2.0 * a @ b.T, min=0.0) + eps)
    rows, cols = torch.nonzero(_mutual_topk(dist[None], k, largest=False)[0], as_tuple=True)
    scores = dist[rows, cols]
    n = min(num_correspondences, scores.numel())
    keep = scores <= threshold
    if int(keep.sum()) < n:  # not enough good pairs: fall back to the n closest, ascending
        scores, order = scores.topk(k=n, largest=False)
        rows, cols = rows[order], cols[order]
    else:
        rows, cols, scores = rows[keep], cols[keep], scores[keep]
    return img_valid[rows], pcd_valid[cols], scores


def image_patch_pixels(height: int, width: int, grid_hw: tuple[int, int], num_levels: int = 3, stride: int = 2):
    """Per level, (n_patches, P) long pixel indices (h * width + w) of the stride-sampled patch pixels, row-major."""
    out = []
    gh, gw = grid_hw
    for lvl in range(num_levels):
        h_c, w_c = gh // 2 ** lvl, gw // 2 ** lvl
        ph, pw = height // h_c, width // w_c
        dh, dw = torch.meshgrid(torch.arange(0, ph, stride), torch.arange(0, pw, stride), indexing="ij")
        r = torch.arange(h_c).view(-1, 1, 1, 1) * ph + dh
        c = torch.arange(w_c).view(1, -1, 1, 1) * pw + dw
        out.append((r * width + c).reshape(h_c * w_c, -1))
    return out


def fine_matching(img_feats_f, pcd_feats_f, img_node, pcd_node, node_level, level_offsets, patch_pixels,
                  pcd_knn_indices, pcd_knn_masks, k: int = 1, threshold: float = 0.75):
    """Inside each coarse pair: s = (cos + 1) / 2 between every patch pixel (valid depth or not) and the
    patch points, mutual top-k with s > threshold, per image level; de-duplicated over levels.

    Returns:
        img_indices (K,) pixel indices (h * W + w), pcd_indices (K,), scores (K,) raw cosine; sorted by
        pixel index then point index (the reference's torch.unique order).
    """
    n_points = pcd_feats_f.shape[0]
    pad = torch.cat([pcd_feats_f, torch.zeros_like(pcd_feats_f[:1])], 0)
    all_i, all_p = [], []
    for lvl, pixels in enumerate(patch_pixels):
        sel = node_level == lvl
        if not bool(sel.any()):
            continue
        img_knn = pixels[img_node[sel] - level_offsets[lvl]]                 # (P, Ki)
        pcd_knn = pcd_knn_indices[pcd_node[sel]]                              # (P, Kc)
        sim = 0.5 * (img_feats_f[img_knn] @ pad[pcd_knn].transpose(1, 2) + 1.0)
        corr = _mutual_topk(sim, k, largest=True) & (sim > threshold) & pcd_knn_masks[pcd_node[sel]][:, None, :]
        b, r, c = torch.nonzero(corr, as_tuple=True)
        all_i.append(img_knn[b, r])
        all_p.append(pcd_knn[b, c])
    if not all_i:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty, torch.zeros(0)
    uniq = torch.unique(torch.cat(all_i) * n_points + torch.cat(all_p))
    img_idx, pcd_idx = uniq // n_points, uniq % n_points
    return img_idx, pcd_idx, (img_feats_f[img_idx] * pcd_feats_f[pcd_idx]).sum(1)
