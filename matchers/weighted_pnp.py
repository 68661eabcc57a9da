"""A differentiable weighted PnP in torch (docs/teamatch.md, L_pose; the teacher's optional pose term).

``weighted_pnp`` = weighted DLT on normalised, conditioned coordinates for the start, then a fixed
number of Gauss-Newton steps on the weighted reprojection error (normalised image coordinates),
every operation in torch, so the pose is differentiable with respect to the weights (and the
points / pixels). ``pose_error`` gives the geodesic rotation error (radians) and the translation
error (metres) used as the loss. Shared by the teacher and TeaMatch, so it lives beside them.
"""

from __future__ import annotations

import torch


def skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = torch.zeros_like(v[..., 0])
    return torch.stack([torch.stack([z, -v[..., 2], v[..., 1]], -1),
                        torch.stack([v[..., 2], z, -v[..., 0]], -1),
                        torch.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, (3,) -> (3, 3); the series form near 0 keeps gradients finite."""
    theta2 = (omega * omega).sum()
    k = skew(omega)
    if float(theta2.detach()) < 1e-10:
        return torch.eye(3, dtype=omega.dtype, device=omega.device) + k + 0.5 * k @ k
    theta = torch.sqrt(theta2)
    return (torch.eye(3, dtype=omega.dtype, device=omega.device) + torch.sin(theta) / theta * k
            + (1 - torch.cos(theta)) / theta2 * k @ k)


def normalised_coords(pixels_xy: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """(N, 2) pixels -> (N, 2) K^-1 [x, y, 1] (first two coordinates)."""
    return torch.stack([(pixels_xy[:, 0] - k[0, 2]) / k[0, 0], (pixels_xy[:, 1] - k[1, 2]) / k[1, 1]], 1)


def weighted_dlt(points: torch.Tensor, uv: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted DLT: (R (3, 3), t (3,)) minimising sum w_i |A_i p|^2, |p| = 1, on points centred and
    scaled by their weighted centroid and RMS radius (Hartley conditioning); R projected onto SO(3)."""
    wn = w / w.sum()
    c = (wn[:, None] * points).sum(0)
    s = torch.sqrt((wn * ((points - c) ** 2).sum(1)).sum() / 3.0) + 1e-12
    x = (points - c) / s
    xh = torch.cat([x, torch.ones_like(x[:, :1])], 1)
    zero = torch.zeros_like(xh)
    a = torch.cat([torch.cat([xh, zero, -uv[:, :1] * xh], 1), torch.cat([zero, xh, -uv[:, 1:] * xh], 1)], 0)
    sw = torch.sqrt(w).repeat(2)[:, None]
    m = (a * sw).T @ (a * sw)
    _, vecs = torch.linalg.eigh(m)
    p = vecs[:, 0].reshape(3, 4)
    # P ~ lambda [s R | R c + t]: pick the sign that puts the (weighted) points in front
    depth = (wn * (xh @ p[2])).sum()
    p = p * torch.where(depth < 0, -1.0, 1.0).to(p.dtype)
    u, sv, vt = torch.linalg.svd(p[:, :3])
    d = torch.det(u @ vt)
    fix = torch.diag(torch.stack([torch.ones_like(d), torch.ones_like(d), d]))
    r = u @ fix @ vt
    lam = sv.mean() / s
    t = p[:, 3] / lam - r @ c
    return r, t


def gauss_newton(points, uv, w, r, t, steps: int = 10, damping: float = 1e-9):
    """``steps`` Gauss-Newton updates T <- exp(delta) T on sum w_i |pi(R p_i + t) - uv_i|^2."""
    eye = torch.eye(6, dtype=points.dtype, device=points.device)
    for _ in range(steps):
        q = points @ r.T + t
        z = torch.clamp(q[:, 2], min=1e-6)
        res = torch.stack([q[:, 0] / z - uv[:, 0], q[:, 1] / z - uv[:, 1]], 1)            # (N, 2)
        dproj = torch.zeros(len(q), 2, 3, dtype=q.dtype, device=q.device)
        dproj[:, 0, 0] = 1 / z
        dproj[:, 1, 1] = 1 / z
        dproj[:, 0, 2] = -q[:, 0] / z ** 2
        dproj[:, 1, 2] = -q[:, 1] / z ** 2
        jq = torch.cat([-skew(q), torch.eye(3, dtype=q.dtype, device=q.device).expand(len(q), 3, 3)], 2)  # (N, 3, 6)
        j = dproj @ jq                                                                  # (N, 2, 6)
        jw = j * w[:, None, None]
        h = torch.einsum("nai,naj->ij", jw, j)
        g = torch.einsum("nai,na->i", jw, res)
        delta = -torch.linalg.solve(h + damping * (torch.trace(h) / 6 + 1e-12) * eye, g)
        rot = so3_exp(delta[:3])
        r, t = rot @ r, rot @ t + delta[3:]
    return r, t


def weighted_pnp(points: torch.Tensor, pixels_xy: torch.Tensor, k: torch.Tensor, w: torch.Tensor,
                 steps: int = 10, init: tuple[torch.Tensor, torch.Tensor] | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose (R, t), p_cam = R p + t, from weighted 2D-3D correspondences.

    Args:
        points: (N, 3) cloud frame (metres). pixels_xy: (N, 2) pixels (x, y). k: (3, 3) intrinsics.
        w: (N,) non-negative weights (N >= 6 with enough non-zero weight).
        init: a starting pose (R, t), e.g. a detached robust PnP-RANSAC solve; default the weighted
            DLT. Gradients reach ``w`` through the Gauss-Newton steps either way.
    """
    uv = normalised_coords(pixels_xy, k)
    r, t = (init[0].detach(), init[1].detach()) if init is not None else weighted_dlt(points, uv, w)
    return gauss_newton(points, uv, w, r, t, steps)


def pose_error(r, t, r_gt, t_gt, eps: float = 1e-12) -> tuple[torch.Tensor, torch.Tensor]:
    """(geodesic rotation error in radians, translation error in metres); smooth at zero:
    theta = 2 asin(|R - R_gt|_F / sqrt 8)."""
    fro = torch.sqrt(((r - r_gt) ** 2).sum() + eps)
    rot = 2 * torch.asin(torch.clamp(fro / 8 ** 0.5, max=1.0))
    return rot, torch.sqrt(((t - t_gt) ** 2).sum() + eps)


def pose_loss_value(r, t, r_gt, t_gt, clip_rad: float = 0.5, clip_m: float = 0.5) -> torch.Tensor:
    """Clipped rotation (rad) + translation (m) error, so an outlier solve cannot dominate."""
    rot, tra = pose_error(r, t, r_gt, t_gt)
    return torch.clamp(rot, max=clip_rad) + torch.clamp(tra, max=clip_m)


def smooth_pose_loss(r, t, r_gt, t_gt) -> torch.Tensor:
    """e / (1 + e) of e = rotation (rad) + translation (m) error: saturates like the clip, but
    keeps a gradient everywhere (the clip has none beyond it)."""
    rot, tra = pose_error(r, t, r_gt, t_gt)
    e = rot + tra
    return e / (1 + e)
