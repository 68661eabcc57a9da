"""Pair representation, degradations, weak probes, the ridge fit and the three teachability losses.

Per sample: z_j = phi([f_I | f_P | c_I | c_P | u_hat | x_hat]); for each degradation mode m the
blocks of the concatenation are degraded (low-rank acts after phi), h = W_B,m z~ (d_h wide), the
ridge solution W* = (H_t^T H_t + lambda I)^-1 H_t^T Y_t is fitted on the teach split in float64 and
detached, P_meta = H_m W* keeps its gradient, and L_corr, L_inlier, L_pose are computed on the meta
split (TEAMATCH.md). Everything here exists only during training.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from ..weighted_pnp import pose_loss_value, weighted_pnp
from .config import TeaMatchConfig


class TeachabilityHeads(nn.Module):
    """phi (concat -> d) and one probe map W_B,m (d -> d_h, no bias) per degradation mode."""

    def __init__(self, fine_dim: int, coarse_dim: int, cfg: TeaMatchConfig):
        super().__init__()
        self.blocks = {"f_i": (0, fine_dim), "f_p": (fine_dim, 2 * fine_dim),
                       "c_i": (2 * fine_dim, 2 * fine_dim + coarse_dim),
                       "c_p": (2 * fine_dim + coarse_dim, 2 * fine_dim + 2 * coarse_dim),
                       "u": (2 * fine_dim + 2 * coarse_dim, 2 * fine_dim + 2 * coarse_dim + 2),
                       "x": (2 * fine_dim + 2 * coarse_dim + 2, 2 * fine_dim + 2 * coarse_dim + 5)}
        self.phi = nn.Linear(2 * fine_dim + 2 * coarse_dim + 5, cfg.d)
        self.probes = nn.ModuleDict({m: nn.Linear(cfg.d, cfg.d_h, bias=False) for m in cfg.mode_list()})


def pair_concat(feats: dict, cand: dict, batch: dict) -> tuple[torch.Tensor, float]:
    """(M, 2 Cf + 2 C + 5) concatenation and the cloud radius (m) used to scale x_hat."""
    h, w = batch["image"].shape
    pts = batch["points"][0]
    centre = pts.mean(0)
    radius = float((pts - centre).norm(dim=1).max().clamp(min=1e-6))
    pix = cand["pix"]
    u_hat = torch.stack([(pix % w).float() / max(w - 1, 1), (pix // w).float() / max(h - 1, 1)], 1)
    x_hat = (pts[cand["pt"]] - centre) / radius
    z = torch.cat([feats["img_feats_f"][pix], feats["pcd_feats_f"][cand["pt"]], feats["img_feats_c"][cand["img_node"]],
                   feats["pcd_feats_c"][cand["pcd_node"]], u_hat.to(pts.dtype), x_hat], 1)
    return z, radius


def degrade(z: torch.Tensor, mode: str, heads: TeachabilityHeads, cfg: TeaMatchConfig, radius: float,
            generator: torch.Generator) -> torch.Tensor:
    """Degrade the blocks of the concatenation for ``mode`` (``lowrank`` and ``none`` leave it)."""
    if mode in ("none", "lowrank"):
        return z
    z = z.clone()
    b = heads.blocks
    if mode == "image":
        a, e = b["f_i"]
        n_drop = int(round(cfg.image_drop * (e - a)))
        drop = torch.randperm(e - a, generator=generator)[:n_drop].to(z.device) + a
        z[:, drop] = 0.0
    elif mode == "geometry":
        a, e = b["f_p"]
        sigma = cfg.geometry_noise * z[:, a:e].detach().std()
        z[:, a:e] = z[:, a:e] + sigma * torch.randn(z[:, a:e].shape, generator=generator).to(z.device)
        a, e = b["x"]
        z[:, a:e] = z[:, a:e] + cfg.geometry_xyz_noise_m / radius * torch.randn(z[:, a:e].shape, generator=generator).to(z.device)
    elif mode == "context":
        for key in ("c_i", "c_p"):
            a, e = b[key]
            z[:, a:e] = 0.0
    else:
        raise ValueError(f"unknown degradation mode {mode!r}")
    return z


def lowrank_projection(z: torch.Tensor, d_b: int, generator: torch.Generator) -> torch.Tensor:
    """Project (M, d) onto a random d_b-dimensional subspace (orthonormal basis redrawn per call)."""
    q, _ = torch.linalg.qr(torch.randn(z.shape[1], d_b, generator=generator, dtype=torch.float64))
    q = q.to(z.dtype).to(z.device)
    return z @ q @ q.T


def teach_meta_split(pair: torch.Tensor, how: str, ratio: float, generator: torch.Generator):
    """Boolean (teach, meta) masks over candidates. ``patch``: whole coarse pairs on one side;
    ``random``: candidates independently; ``none``: every candidate on both sides."""
    n = len(pair)
    if how == "none":
        ones = torch.ones(n, dtype=torch.bool, device=pair.device)
        return ones, ones
    if how == "random":
        teach = torch.rand(n, generator=generator).to(pair.device) < ratio
        return teach, ~teach
    if how == "patch":
        ids = torch.unique(pair)
        perm = ids[torch.randperm(len(ids), generator=generator).to(pair.device)]
        n_teach = int(round(ratio * len(ids)))
        is_teach = torch.zeros(int(pair.max()) + 1 if n else 0, dtype=torch.bool, device=pair.device)
        is_teach[perm[:n_teach]] = True
        teach = is_teach[pair]
        return teach, ~teach
    raise ValueError(f"unknown split {how!r}")


def ridge_solution(h_teach: torch.Tensor, y_teach: torch.Tensor, lam: float) -> torch.Tensor:
    """W* = (H^T H + lam I)^-1 H^T y by a float64 Cholesky solve, detached. (d_h,)"""
    h = h_teach.detach().double()
    y = y_teach.detach().double().reshape(-1, 1)
    a = h.T @ h + lam * torch.eye(h.shape[1], dtype=torch.float64, device=h.device)
    chol = torch.linalg.cholesky(a)
    return torch.cholesky_solve(h.T @ y, chol).reshape(-1)


def project_xy(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """(N, 3) camera-frame points -> (N, 2) pixels (x, y); depth clamped at 1e-6 m."""
    z = q[:, 2].clamp(min=1e-6)
    return torch.stack([k[0, 0] * q[:, 0] / z + k[0, 2], k[1, 1] * q[:, 1] / z + k[1, 2]], 1)


def candidate_residuals(cand: dict, batch: dict, cfg: TeaMatchConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth residual r_j of every candidate and a validity mask: reprojection error of x_j
    against u_j in full-resolution pixels (default), or the 3D distance to the back-projected pixel
    (only where the pixel has depth)."""
    gt = batch["gt"]
    t = gt["cam_from_cloud"]
    pts = batch["points"][0][cand["pt"]] @ t[:3, :3].T + t[:3, 3]
    h, w = batch["image"].shape
    if cfg.inlier_residual == "3d":
        img = gt["img_points"][cand["pix"]]
        return (img - pts).norm(dim=1), img[:, 2] > 0
    proj = project_xy(pts, gt["intrinsics"])
    pix = torch.stack([(cand["pix"] % w).to(proj.dtype), (cand["pix"] // w).to(proj.dtype)], 1)
    return (proj - pix).norm(dim=1) * batch["scale"], pts[:, 2] > 1e-6


def teach_losses(feats: dict, batch: dict, cand: dict, heads: TeachabilityHeads, cfg: TeaMatchConfig,
                 generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Per-mode L_corr, L_inlier, L_pose averaged over modes, plus ``teach`` = the weighted sum.

    Returns an empty dict when the sample has too few candidates on either side (2 d_h each).
    """
    losses = cfg.loss_set()
    teach, meta = teach_meta_split(cand["pair"], cfg.split, cfg.teach_ratio, generator)
    if int(teach.sum()) < 2 * cfg.d_h or int(meta.sum()) < 2 * cfg.d_h or not losses:
        return {}
    z_cat, radius = pair_concat(feats, cand, batch)
    y = torch.sigmoid(cand["logit"] / cfg.target_temperature)
    if cfg.detach_targets:
        y = y.detach()
    resid, res_ok = candidate_residuals(cand, batch, cfg)
    delta = cfg.inlier_delta_m if cfg.inlier_residual == "3d" else cfg.inlier_delta_px
    q = torch.exp(-(resid / delta) ** 2).detach()
    terms = {k: [] for k in ("corr", "inlier", "pose")}
    for mode, probe in heads.probes.items():
        z = heads.phi(degrade(z_cat, mode, heads, cfg, radius, generator))
        if mode == "lowrank":
            z = lowrank_projection(z, cfg.d_b, generator)
        hh = probe(z)
        w_star = ridge_solution(hh[teach], y[teach], cfg.ridge_lambda)
        p_meta = hh[meta] @ w_star.to(hh.dtype)
        if "corr" in losses:
            terms["corr"].append(((p_meta - y[meta]) ** 2).mean())
        p = torch.sigmoid(p_meta)
        if "inlier" in losses:
            ok = res_ok[meta]
            soft_ir = (p[ok] * q[meta][ok]).sum() / (p[ok].sum() + 1e-8)
            terms["inlier"].append(1.0 - soft_ir)
        if "pose" in losses:
            terms["pose"].append(_pose_term(p, cand, meta, batch, cfg, generator))
    out = {f"teach_{k}": torch.stack(v).mean() for k, v in terms.items() if v}
    beta = {"corr": cfg.beta_corr, "inlier": cfg.beta_inlier, "pose": cfg.beta_pose}
    out["teach"] = sum(beta[k] * out[f"teach_{k}"] for k in terms if terms[k])
    return out


def _pose_term(p: torch.Tensor, cand: dict, meta: torch.Tensor, batch: dict, cfg: TeaMatchConfig,
               generator: torch.Generator) -> torch.Tensor:
    """L_pose on (a random subset of at most ``pose_max_candidates`` of) the meta candidates, weights p_j."""
    gt = batch["gt"]
    w_img = batch["image"].shape[1]
    idx = torch.nonzero(meta, as_tuple=True)[0]
    sub = torch.arange(len(idx), device=idx.device)
    if len(idx) > cfg.pose_max_candidates:   # the PnP's float64 backward dominates the step otherwise
        sub = torch.randperm(len(idx), generator=generator)[: cfg.pose_max_candidates].to(idx.device)
    idx = idx[sub]
    pix = cand["pix"][idx]
    pixels = torch.stack([(pix % w_img).double(), (pix // w_img).double()], 1)
    pts = batch["points"][0][cand["pt"][idx]].double()
    k = gt["intrinsics"].double()
    cam = gt["cam_from_cloud"].double()
    weights = p[sub].double()
    if cfg.pose_grad == "full":
        r, t = weighted_pnp(pts, pixels, k, weights, cfg.pose_steps)
        return pose_loss_value(r, t, cam[:3, :3], cam[:3, 3]).to(p.dtype)
    with torch.no_grad():   # proxy: detached solve, gradient through the weights of its reprojection error
        r, t = weighted_pnp(pts, pixels, k, weights.detach(), cfg.pose_steps)
        proj = project_xy(pts @ r.T + t, k)
        err = torch.clamp(((proj - pixels).norm(dim=1) * batch["scale"] / cfg.inlier_delta_px) ** 2, max=1.0)
    return ((weights * err).sum() / (weights.sum() + 1e-8)).to(p.dtype)
