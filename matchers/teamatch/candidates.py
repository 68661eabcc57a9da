"""Training-time candidates M = {(u_j, x_j, s_j, g_j)} from the teacher's current features (docs/teamatch.md).

Coarse patch pairs: the teacher's mutual top-k pairs (as at inference; never empty, coarse matching
falls back to 96 pairs), plus the ground-truth patch pairs when ``add_gt_pairs`` (the literal
reading; off by default: they made 94-97 % of the candidates). Inside each pair the stride-sampled
patch pixels keep their top-k points by fine cosine similarity (no threshold).
s_j = (cosine - logit_center) / temperature: a centred logit, 0 at the teacher's fine acceptance
threshold (similarity (cos + 1) / 2 = 0.75, i.e. cos = 0.5); ``logit_center = 0`` is the literal
reading. g_j is the index of the candidate's coarse pair. At most ``max_candidates`` per sample:
``candidate_cap = "per-pair"`` keeps every coarse pair and subsamples the pixels inside each (the
probes then see many patches); ``"whole-pairs"`` (literal) shuffles the pairs and takes them whole
until the cap (~5 pairs at 480x640).
"""

from __future__ import annotations

import torch
from i2pbench_matchers.matr.matching import coarse_matching, image_patch_pixels

from .config import TeaMatchConfig


def level_offsets(grid_hw, num_levels: int = 3) -> list[int]:
    gh, gw = grid_hw
    sizes = [(gh >> i) * (gw >> i) for i in range(num_levels)]
    return [sum(sizes[:i]) for i in range(num_levels)]


def training_candidates(feats: dict, batch: dict, model_cfg, cfg: TeaMatchConfig,
                        generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Candidates of one sample.

    Args:
        feats: the teacher's declared outputs (``MATR.OUTPUTS``); fine image features at full model
            resolution (h*w, Cf). batch: the sample (image, node masks, point patches, gt).

    Returns:
        ``pix`` (M,) pixel index h*w, ``pt`` (M,) point index, ``img_node`` / ``pcd_node`` (M,) their
        patches, ``pair`` (M,) coarse pair id in [0, P), ``logit`` (M,) s_j (with gradient).
    """
    f_i, f_p = feats["img_feats_f"], feats["pcd_feats_f"]
    dev = f_i.device
    with torch.no_grad():
        img_node, pcd_node, _ = coarse_matching(feats["img_feats_c"], feats["pcd_feats_c"], batch["img_node_mask"],
                                                batch["pcd_node_mask"], model_cfg.coarse_k, model_cfg.coarse_threshold,
                                                model_cfg.coarse_num_correspondences)
        n_c = feats["pcd_feats_c"].shape[0]
        keys = img_node * n_c + pcd_node
        if cfg.add_gt_pairs and len(batch["gt"].get("node_img", [])):
            keys = torch.cat([keys, batch["gt"]["node_img"].to(dev) * n_c + batch["gt"]["node_pcd"].to(dev)])
        keys = torch.unique(keys)
        img_node, pcd_node = keys // n_c, keys % n_c
        h, w = batch["image"].shape
        offsets = level_offsets(model_cfg.grid_hw)
        levels = torch.bucketize(img_node, torch.tensor(offsets[1:], device=dev), right=True)
        pixels = [p.to(dev) for p in image_patch_pixels(h, w, model_cfg.grid_hw)]
        per_pair = torch.tensor([p.shape[1] for p in pixels], device=dev)[levels] * cfg.fine_topk
        pixels_per_pair = None
        if cfg.candidate_cap == "whole-pairs":
            order = torch.randperm(len(keys), generator=generator).to(dev)
            keep = order[torch.cumsum(per_pair[order], 0) <= cfg.max_candidates]
            if len(keep) == 0:
                keep = order[:1]
            keep = keep.sort()[0]
            img_node, pcd_node, levels = img_node[keep], pcd_node[keep], levels[keep]
        elif int(per_pair.sum()) > cfg.max_candidates:
            # every pair stays; each keeps the same number of its pixels (at least one)
            pixels_per_pair = max(1, cfg.max_candidates // (len(keys) * cfg.fine_topk))
        pad = torch.cat([f_p, torch.zeros_like(f_p[:1])], 0)
        out = {k: [] for k in ("pix", "pt", "img_node", "pcd_node", "pair")}
        for lvl, pix_table in enumerate(pixels):
            sel = torch.nonzero(levels == lvl, as_tuple=True)[0]
            if len(sel) == 0:
                continue
            pix = pix_table[img_node[sel] - offsets[lvl]]                          # (P, Ki)
            if pixels_per_pair is not None and pix.shape[1] > pixels_per_pair:
                cols = torch.randperm(pix.shape[1], generator=generator)[:pixels_per_pair].to(dev)
                pix = pix[:, cols.sort()[0]]
            pts = batch["pcd_knn_indices"][pcd_node[sel]]                          # (P, Kc)
            valid = batch["pcd_knn_mask"][pcd_node[sel]]
            sim = f_i[pix] @ pad[pts].transpose(1, 2)                              # (P, Ki, Kc)
            sim = sim.masked_fill(~valid[:, None, :], float("-inf"))
            k = min(cfg.fine_topk, pts.shape[1])
            top = sim.topk(k, dim=2)
            ok = torch.isfinite(top.values)
            b, r, c = torch.nonzero(ok, as_tuple=True)
            out["pix"].append(pix[b, r])
            out["pt"].append(pts[b, top.indices[b, r, c]])
            out["img_node"].append(img_node[sel][b])
            out["pcd_node"].append(pcd_node[sel][b])
            out["pair"].append(sel[b])
        res = {k: torch.cat(v) if v else torch.zeros(0, dtype=torch.long, device=dev) for k, v in out.items()}
    res["logit"] = ((f_i[res["pix"]] * f_p[res["pt"]]).sum(1) - cfg.logit_center) / cfg.logit_temperature
    return res
