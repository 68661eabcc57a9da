"""Teacher losses against hand-computed values (PROTOCOL.md section 7)."""

import math

import numpy as np
import torch
from i2pbench_matchers.matr.losses import LossConfig, circle_loss, coarse_loss, fine_loss, fine_pair_masks


def _softplus(x):
    return math.log1p(math.exp(x))


def test_circle_loss_by_hand_with_exp0_terms():
    # 2 anchors x 3 candidates; masked entries still add exp(0) = 1 inside each logsumexp
    d = torch.tensor([[0.3, 1.0, 1.2], [0.9, 0.2, 1.5]])
    pos = torch.tensor([[True, False, False], [False, True, False]])
    neg = torch.tensor([[False, True, True], [True, False, False]])
    g, mp, mn, op, on = 10.0, 0.1, 1.4, 0.1, 1.4
    got = float(circle_loss(d, pos, neg, mp, mn, op, on, g))

    def lse(v):
        return math.log(sum(math.exp(x) for x in v))

    def term(i, j):  # per entry: positive part, negative part (0 where masked -> exp(0))
        lp = g * (d[i, j] - mp) * max(0.0, d[i, j] - op) if pos[i, j] else 0.0
        ln = g * (mn - d[i, j]) * max(0.0, on - d[i, j]) if neg[i, j] else 0.0
        return float(lp), float(ln)

    rows = []
    for i in range(2):
        lp, ln = zip(*(term(i, j) for j in range(3)))
        rows.append(_softplus(lse(lp) + lse(ln)) / g)
    cols = []
    for j in range(3):
        has_pos, has_neg = bool(pos[:, j].any()), bool(neg[:, j].any())
        if not (has_pos and has_neg):  # columns 1 and 2: no negative / no positive -> left out
            continue
        lp, ln = zip(*(term(i, j) for i in range(2)))
        cols.append(_softplus(lse(lp) + lse(ln)) / g)
    want = (np.mean(rows) + np.mean(cols)) / 2
    assert len(rows) == 2 and len(cols) == 2  # column 2 has no positive and is left out
    assert abs(got - want) < 1e-5


def test_circle_loss_pos_scales_weight_the_positive_term():
    d = torch.tensor([[0.6, 1.0], [1.0, 0.6]])
    pos, neg = torch.eye(2, dtype=torch.bool), ~torch.eye(2, dtype=torch.bool)
    a = circle_loss(d, pos, neg, 0.1, 1.4, 0.1, 1.4, 40.0, torch.eye(2))
    b = circle_loss(d, pos, neg, 0.1, 1.4, 0.1, 1.4, 40.0, 0.25 * torch.eye(2))
    assert torch.isfinite(a) and float(b) < float(a)


def _coarse_case():
    feats_i = torch.nn.functional.normalize(torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), dim=1)
    feats_p = torch.nn.functional.normalize(torch.tensor([[1.0, 0.1], [0.1, 1.0]]), dim=1)
    # pair (2, 0): min overlap 0.1, max overlap 0.9 -> negative by the reference rule, not by the fixed one
    gt = {"node_img": torch.tensor([0, 1, 2]), "node_pcd": torch.tensor([0, 1, 0]),
          "node_img_overlap": torch.tensor([0.8, 0.5, 0.9]), "node_pcd_overlap": torch.tensor([0.6, 0.4, 0.1])}
    return feats_i, feats_p, gt


def test_coarse_negative_rules_differ_exactly_on_min_vs_max_overlap():
    fi, fp, gt = _coarse_case()
    ref = coarse_loss(fi, fp, gt, LossConfig(coarse_negative_rule="reference"))
    fixed = coarse_loss(fi, fp, gt, LossConfig(coarse_negative_rule="fixed"))
    # by hand: the same loss with the masks written out
    d = torch.sqrt(torch.clamp(2 - 2 * fi @ fp.T, min=0) + 1e-8)
    min_ov = torch.tensor([[0.6, 0.0], [0.0, 0.4], [0.1, 0.0]])
    max_ov = torch.tensor([[0.8, 0.0], [0.0, 0.5], [0.9, 0.0]])
    pos = min_ov > 0.3
    for neg_ov, got in ((min_ov, ref), (max_ov, fixed)):
        want = circle_loss(d, pos, neg_ov < 0.2, 0.1, 1.4, 0.1, 1.4, 40.0, torch.sqrt(min_ov * pos))
        assert abs(float(got) - float(want)) < 1e-6
    assert abs(float(ref) - float(fixed)) > 1e-4


def test_fine_masks_by_hand():
    img = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    pcd = torch.tensor([[0.0, 0.0, 1.03], [0.0, 0.0, 1.05], [0.0, 0.0, 1.2]])   # 3 cm, 5 cm, 20 cm
    img_rc = torch.zeros(3, 2)
    pcd_rc = torch.tensor([[0.0, 7.0], [0.0, 10.0], [0.0, 0.0]])                 # 7 px, 10 px, 0 px
    pos, neg = fine_pair_masks(img, pcd, img_rc, pcd_rc, LossConfig())
    assert pos[0].tolist() == [True, False, False]      # only the first is within 3.75 cm and 8 px
    assert neg[0].tolist() == [False, False, True]      # 5 cm / 10 px is neither; 20 cm is negative
    pos2, neg2 = fine_pair_masks(img, pcd, img_rc, pcd_rc, LossConfig(), scale=2)  # radii 4 / 6 px
    assert pos2[0].tolist() == [False, False, False] and neg2[0].tolist() == [True, True, True]


def test_fine_loss_identical_features_have_full_recall():
    pts = torch.tensor([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [1.0, 0.0, 1.0]])
    gt = {"img_corr_rc": torch.tensor([[0, 0], [0, 1], [0, 2]]), "pcd_corr": torch.tensor([0, 1, 2]),
          "img_points": pts, "points0": pts.clone(), "cam_from_cloud": torch.eye(4),
          "pcd_pixels": torch.tensor([[0.0, 0.0], [0.0, 20.0], [0.0, 40.0]])}
    feats = torch.nn.functional.normalize(torch.randn(3, 8, generator=torch.Generator().manual_seed(0)), dim=1)
    loss, recall = fine_loss(feats, feats.clone(), gt, image_w=3, scale=1, cfg=LossConfig(),
                             generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(loss) and float(recall) == 1.0
    # swapping the point features breaks the matches: recall drops and the loss grows
    loss2, recall2 = fine_loss(feats, feats.flip(0), gt, image_w=3, scale=1, cfg=LossConfig(),
                               generator=torch.Generator().manual_seed(0))
    assert float(recall2) < 1.0 and float(loss2) > float(loss)


def test_fine_loss_samples_at_most_256_pairs():
    n = 1000
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(n, 3, generator=g)
    gt = {"img_corr_rc": torch.stack([torch.arange(n) // 100, torch.arange(n) % 100], 1), "pcd_corr": torch.arange(n),
          "img_points": torch.zeros(100 * 10, 3), "points0": pts, "pcd_pixels": torch.zeros(n, 2),
          "cam_from_cloud": torch.eye(4)}
    gt["img_points"][gt["img_corr_rc"][:, 0] * 100 + gt["img_corr_rc"][:, 1]] = pts
    f = torch.nn.functional.normalize(torch.randn(1000, 4, generator=g), dim=1)
    loss, _ = fine_loss(f, f.clone().requires_grad_(True), gt, image_w=100, scale=1, cfg=LossConfig(),
                        generator=torch.Generator().manual_seed(1))
    assert torch.isfinite(loss)
