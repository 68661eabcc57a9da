"""Pair representation, degradations, weak probes, the ridge fit and the three teachability losses.

Per sample: z_j = phi([f_I | f_P | c_I | c_P | u_hat | x_hat]); for each degradation mode m the
blocks of the concatenation are degraded (low-rank acts after phi), h = W_B,m z~ (d_h wide), the
ridge solution W* = (H_t^T H_t + lambda I)^-1 H_t^T Y_t is fitted on the teach split in float64 and
detached, P_meta = H_m W* keeps its gradient, and L_corr, L_inlier, L_pose are computed on the meta
split (docs/teamatch.md). Everything here exists only during training.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from i2pbench.pose import solve_pnp_opencv
from i2pbench.types import Intrinsics

from ..weighted_pnp import pose_loss_value, smooth_pose_loss, weighted_pnp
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
    # the probes' regression target: y = sigmoid(s / tau) on its (0, 1) scale, or the logit s / tau
    # itself (probe_output = "logit")
    y = cand["logit"] / cfg.target_temperature
    if cfg.probe_output != "logit":
        y = torch.sigmoid(y)
    if cfg.detach_targets:
        y = y.detach()
    resid, res_ok = candidate_residuals(cand, batch, cfg)
    delta = cfg.inlier_delta_m if cfg.inlier_residual == "3d" else cfg.inlier_delta_px
    q = torch.exp(-(resid / delta) ** 2).detach()
    terms = {k: [] for k in ("corr", "inlier", "pose")}
    diag = {k: [] for k in ("r2", "p_std", "softir")}
    y_var = y[meta].detach().var()
    # the pose subset and its RANSAC start depend on the candidates only: once per sample, not per mode
    true_inlier = res_ok & (resid < delta)   # ground truth: the candidate is a correct correspondence
    pose_setup = _pose_setup(cand, meta, batch, cfg, generator, true_inlier) if "pose" in losses else None
    for mode, probe in heads.probes.items():
        z = heads.phi(degrade(z_cat, mode, heads, cfg, radius, generator))
        if mode == "lowrank":
            z = lowrank_projection(z, cfg.d_b, generator)
        hh = probe(z)
        w_star = ridge_solution(hh[teach], y[teach], cfg.ridge_lambda)
        p_meta = hh[meta] @ w_star.to(hh.dtype)
        l_corr = ((p_meta - y[meta]) ** 2).mean()
        if "corr" in losses:
            terms["corr"].append(l_corr)
        p = probe_confidence(p_meta, cfg.probe_output)
        ok = res_ok[meta]
        soft_ir = (p[ok] * q[meta][ok]).sum() / (p[ok].sum() + 1e-8)
        if "inlier" in losses:
            terms["inlier"].append(1.0 - soft_ir)
        if "pose" in losses:
            terms["pose"].append(_pose_term(p, pose_setup, batch, cfg))
        diag["r2"].append(1.0 - l_corr.detach() / (y_var + 1e-12))
        diag["p_std"].append(p.detach().std())
        diag["softir"].append(soft_ir.detach())
    out = {f"teach_{k}": torch.stack(v).mean() for k, v in terms.items() if v}
    if pose_setup is not None:   # 1 where this sample's L_pose gave no gradient (too few correct candidates)
        out["teach_pose_gated"] = torch.tensor(float(pose_setup["gated"]))
        out["diag_pose_true_share"] = torch.tensor(pose_setup["true_share"])   # correct share of the subset
    beta = {"corr": cfg.beta_corr, "inlier": cfg.beta_inlier, "pose": cfg.beta_pose}
    out["teach"] = sum(beta[k] * out[f"teach_{k}"] for k in terms if terms[k])
    # diagnostics (logged, no gradient): probe R^2 = 1 - L_corr / var(Y_meta), the spread of p,
    # SoftIR beside the mean q of the meta candidates (the SoftIR of a probe with no preference)
    out |= {f"diag_{k}": torch.stack(v).mean() for k, v in diag.items()}
    out["diag_mean_q"] = q[meta][res_ok[meta]].mean() if bool(res_ok[meta].any()) else torch.tensor(0.0)
    out["diag_target_var"] = y_var
    return out


def probe_confidence(p_meta: torch.Tensor, how: str) -> torch.Tensor:
    """p_j from the probe's prediction: ``clamp`` to [0, 1] (the default: P_meta regresses y on
    y's own scale, so its preference survives), ``sigmoid`` (the paper's formula taken literally:
    squeezes P_meta in (0, 1) into [0.5, 0.73]) or ``logit`` (sigmoid of a predicted logit)."""
    if how == "clamp":
        return p_meta.clamp(0.0, 1.0)
    if how in ("sigmoid", "logit"):
        return torch.sigmoid(p_meta)
    raise ValueError(f"unknown probe_output {how!r}")


def _pose_setup(cand: dict, meta: torch.Tensor, batch: dict, cfg: TeaMatchConfig, generator: torch.Generator,
                true_inlier: torch.Tensor):
    """The pose term's candidates (a subset of at most ``pose_max_candidates`` of the meta
    candidates, as indices into them), their pixels and points, and the Gauss-Newton start.

    Corrected reading (defaults): the subset spreads over the coarse pairs (``pose_subset =
    "pair"``: an equal share of each pair, so inliers from several patches are present),
    Gauss-Newton starts from a detached PnP-RANSAC pose of the subset (``pose_start = "ransac"``),
    and ``gated`` is True where fewer than ``pose_min_inlier_ratio`` of the subset are correct
    correspondences (``true_inlier``, the ground-truth residual under the inlier threshold) or
    RANSAC finds no start: no weighting of such a subset can give a pose, so L_pose would only add
    the noise of an ill-conditioned solve (with the gate off, a failed RANSAC falls back to the
    weighted DLT). Literal: a random subset and the DLT start, never gated."""
    w_img = batch["image"].shape[1]
    idx = torch.nonzero(meta, as_tuple=True)[0]
    sub = pose_subset(cand["pair"][idx], cfg.pose_max_candidates, cfg.pose_subset, generator)
    idx = idx[sub]
    pix = cand["pix"][idx]
    pixels = torch.stack([(pix % w_img).double(), (pix // w_img).double()], 1)
    pts = batch["points"][0][cand["pt"][idx]].double()
    k = batch["gt"]["intrinsics"].double()
    init, gated = None, False
    share = float(true_inlier[idx].double().mean())   # NaN for an empty subset
    if cfg.pose_grad == "full" and cfg.pose_start == "ransac":
        init = ransac_start(pixels, pts, k, cfg.inlier_delta_px / batch["scale"])
        if cfg.pose_min_inlier_ratio > 0:   # too few correct correspondences to select: no gradient
            gated = init is None or not share >= cfg.pose_min_inlier_ratio   # NaN: gated
    return {"sub": sub, "pixels": pixels, "points": pts, "k": k, "init": init, "gated": gated,
            "true_share": share}


def _pose_term(p: torch.Tensor, setup: dict, batch: dict, cfg: TeaMatchConfig) -> torch.Tensor:
    """L_pose with weights p_j on the candidates of :func:`_pose_setup`: the smooth e / (1 + e)
    (default) or the literal clip at 0.5 rad + 0.5 m (no gradient beyond it). A gated sample's
    value is computed from detached weights: it is logged and adds a constant, no gradient."""
    sub, pixels, pts, k = setup["sub"], setup["pixels"], setup["points"], setup["k"]
    cam = batch["gt"]["cam_from_cloud"].double()
    weights = p[sub].double()
    if setup.get("gated"):   # logged as it would read, but no gradient (see TeaMatchConfig.pose_min_inlier_ratio)
        weights = weights.detach()
    if cfg.pose_grad == "full":
        r, t = weighted_pnp(pts, pixels, k, weights, cfg.pose_steps, init=setup["init"])
        loss = smooth_pose_loss if cfg.pose_loss == "smooth" else pose_loss_value
        return loss(r, t, cam[:3, :3], cam[:3, 3]).to(p.dtype)
    with torch.no_grad():   # proxy: detached solve, gradient through the weights of its reprojection error
        r, t = weighted_pnp(pts, pixels, k, weights.detach(), cfg.pose_steps)
        proj = project_xy(pts @ r.T + t, k)
        err = torch.clamp(((proj - pixels).norm(dim=1) * batch["scale"] / cfg.inlier_delta_px) ** 2, max=1.0)
    return ((weights * err).sum() / (weights.sum() + 1e-8)).to(p.dtype)


def pose_subset(pair: torch.Tensor, cap: int, how: str, generator: torch.Generator) -> torch.Tensor:
    """Indices (into ``pair``) of at most ``cap`` candidates: ``random`` uniformly, ``pair`` an equal
    share of every coarse pair (the rest of the cap, if any, uniformly)."""
    n = len(pair)
    if n <= cap:
        return torch.arange(n, device=pair.device)
    order = torch.randperm(n, generator=generator).to(pair.device)
    if how == "random":
        return order[:cap]
    ids, group = torch.unique(pair[order], return_inverse=True)
    share = max(1, cap // len(ids))
    # rank of each candidate within its pair, in the random order (a stable sort keeps that order)
    by_group = torch.argsort(group, stable=True)
    starts = torch.searchsorted(group[by_group], torch.arange(len(ids), device=pair.device))
    rank = torch.empty(n, dtype=torch.long, device=pair.device)
    rank[by_group] = torch.arange(n, device=pair.device) - starts[group[by_group]]
    first = order[rank < share]
    rest = order[rank >= share]
    return torch.cat([first, rest])[:cap]


def ransac_start(pixels: torch.Tensor, points: torch.Tensor, k: torch.Tensor, threshold_px: float):
    """A detached PnP-RANSAC pose (R, t) of the candidates, or None when RANSAC finds none.
    2,000 iterations: a start, not the answer."""
    kk = k.detach().cpu().numpy()
    intr = Intrinsics(float(kk[0, 0]), float(kk[1, 1]), float(kk[0, 2]), float(kk[1, 2]))
    res = solve_pnp_opencv(pixels.detach().cpu().numpy(), points.detach().cpu().numpy(), intr,
                           reprojection_px=threshold_px, max_iterations=2000, confidence=0.99)
    if not res.success:
        return None
    t = torch.as_tensor(res.cam_from_cloud, dtype=points.dtype, device=points.device)
    return t[:3, :3], t[:3, 3]
