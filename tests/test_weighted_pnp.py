"""The differentiable weighted PnP (TEAMATCH.md L_pose): accuracy, gradients, outlier weighting."""

import numpy as np
import torch
from i2pbench_matchers.weighted_pnp import pose_error, so3_exp, weighted_pnp
from scipy.spatial.transform import Rotation

K = torch.tensor([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]], dtype=torch.float64)


def _scene(n=200, seed=0, noise_px=1.0):
    rng = np.random.default_rng(seed)
    r = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    t = np.array([0.1, -0.2, 0.3])
    cam = np.stack([rng.uniform(-1, 1, n), rng.uniform(-0.8, 0.8, n), rng.uniform(1.0, 4.0, n)], 1)
    pts = (cam - t) @ r                       # cloud frame: p = R^T (q - t)
    pix = cam[:, :2] / cam[:, 2:] * 585.0 + [320, 240] + rng.normal(0, noise_px, (n, 2))
    as_t = lambda x: torch.tensor(x, dtype=torch.float64)
    return as_t(pts), as_t(pix), as_t(r), as_t(t)


def test_recovers_a_known_pose_from_noisy_weighted_correspondences():
    pts, pix, r_gt, t_gt = _scene(noise_px=1.0)
    w = torch.rand(len(pts), generator=torch.Generator().manual_seed(0), dtype=torch.float64) + 0.5
    r, t = weighted_pnp(pts, pix, K, w)
    rot, tra = pose_error(r, t, r_gt, t_gt)
    assert np.degrees(float(rot)) < 0.5 and float(tra) < 0.01
    assert abs(float(torch.det(r)) - 1) < 1e-9


def test_gradients_with_respect_to_the_weights_pass_gradcheck():
    pts, pix, r_gt, t_gt = _scene(n=12, seed=1, noise_px=2.0)
    w0 = torch.linspace(0.5, 1.5, 12, dtype=torch.float64).requires_grad_(True)

    def f(w):
        r, t = weighted_pnp(pts, pix, K, w, steps=5)
        return torch.cat([r.reshape(-1), t])

    assert torch.autograd.gradcheck(f, (w0,), eps=1e-6, atol=1e-5)


def test_down_weighting_outliers_moves_the_pose_toward_the_truth():
    pts, pix, r_gt, t_gt = _scene(n=100, seed=2, noise_px=0.5)
    pix = pix.clone()
    pix[:30] += torch.tensor([60.0, -45.0], dtype=torch.float64)        # 30 % gross outliers
    errs = []
    for w_out in (1.0, 0.3, 0.01):
        w = torch.ones(100, dtype=torch.float64)
        w[:30] = w_out
        rot, tra = pose_error(*weighted_pnp(pts, pix, K, w), r_gt, t_gt)
        errs.append(float(rot) + float(tra))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.02
    # and the gradient of the error w.r.t. an outlier's weight is positive (lowering it helps)
    w = torch.ones(100, dtype=torch.float64, requires_grad=True)
    rot, tra = pose_error(*weighted_pnp(pts, pix, K, w), r_gt, t_gt)
    (rot + tra).backward()
    assert float(w.grad[:30].mean()) > 0 > float(w.grad[30:].mean())


def test_so3_exp_matches_scipy():
    v = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    assert torch.allclose(so3_exp(v), torch.tensor(Rotation.from_rotvec(v.numpy()).as_matrix()), atol=1e-12)
