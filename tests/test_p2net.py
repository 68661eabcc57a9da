"""P2-Net: detection scores and shapes on a real-geometry input, the losses against an independent
computation, the loss falls when overfitting one batch, keypoint selection, presets and params."""

import dataclasses

import numpy as np
import pytest
import torch
from helpers import overfit_one_batch
from i2pbench_matchers.fcgf2d3d.model import PRESETS as FCGF_PRESETS
from i2pbench_matchers.matr.inputs import build_input
from i2pbench_matchers.p2net.matcher import P2NetMatcher
from i2pbench_matchers.p2net.model import PRESETS, P2Net, image_scores, point_scores
from i2pbench_matchers.p2net.task import P2NetLossConfig, P2NetTask, p2net_loss
from scenes import box_scene

from i2pbench.matcher import create_matcher


def test_presets_are_the_fcgf_networks_with_published_widths():
    for name in ("paper", "cpu"):
        assert sum(p.numel() for p in P2Net(PRESETS[name]).parameters()) == \
            {"paper": 23_664_256, "cpu": 3_250_480}[name]
        base = {f.name for f in dataclasses.fields(FCGF_PRESETS[name])}
        assert all(getattr(PRESETS[name], k) == getattr(FCGF_PRESETS[name], k) for k in base
                   if k != "num_correspondences")


def test_forward_gives_descriptors_and_positive_scores_of_the_documented_shapes():
    pair, target, _ = box_scene()
    cfg = PRESETS["cpu"]
    inp = build_input(pair.image, pair.points[:3000], pair.intrinsics, cfg.input_config(),
                      list(cfg.default_neighbor_limits), depth=target.depth)
    b = inp.to_torch()
    torch.manual_seed(0)
    with torch.no_grad():
        out = P2Net(cfg).eval()(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"],
                                b["upsampling"], 2)
    n = len(inp.points[0])
    assert out["img_feats_f"].shape == (120 * 160, 64) and out["img_scores"].shape == (120 * 160,)
    assert out["pcd_feats_f"].shape == (n, 64) and out["pcd_scores"].shape == (n,)
    assert bool((out["img_scores"] > 0).all()) and bool((out["pcd_scores"] > 0).all())


def test_scores_are_peakiness_of_the_normalised_map():
    raw = torch.zeros(1, 4, 5, 5)
    raw[0, 2, 2, 2] = 3.0                               # one peak in one channel
    s = image_scores(raw).reshape(5, 5)
    assert int(s.argmax()) == 12 and float(s[2, 2]) > 2 * float(s[0, 0])
    x = raw / 3.0
    pooled = torch.nn.functional.avg_pool2d(torch.nn.functional.pad(x, [1] * 4, mode="reflect"), 3, stride=1)
    alpha = torch.nn.functional.softplus(x - pooled)
    beta = torch.nn.functional.softplus(x - x.mean(1, keepdim=True))
    assert torch.allclose(s.flatten(), (alpha * beta).amax(1).flatten())
    # points: the local mean runs over the radius neighbours (padding = N excluded)
    pts = torch.zeros(3, 2)
    pts[1, 0] = 1.0
    nbr = torch.tensor([[0, 1, 3], [1, 0, 3], [2, 3, 3]])
    sp = point_scores(pts, nbr)
    assert int(sp.argmax()) == 1 and sp.shape == (3,)


@pytest.fixture(scope="module")
def sample(tiny_synthetic):
    task = P2NetTask(tiny_synthetic[0] / "out", "cpu", {"max_points_train": 2000})
    task.load_state(task.prepare_state())
    return task, task.sample(0, seed=5)


def test_losses_equal_an_independent_computation(sample):
    task, batch = sample
    torch.manual_seed(0)
    model = task.build_model()
    with torch.no_grad():
        feats = model(*task.forward_inputs(batch, "cpu"))
        cfg = P2NetLossConfig(max_correspondences=64, descriptor_form="similarity")
        out = p2net_loss(feats, batch, cfg, torch.Generator().manual_seed(2))
        dist = p2net_loss(feats, batch, P2NetLossConfig(max_correspondences=64), torch.Generator().manual_seed(2))
    from i2pbench_matchers.matr.losses import sampled_fine_pairs

    gt = dict(batch["gt"], points0=batch["points"][0])
    pix, pts, pos, neg = sampled_fine_pairs(gt, batch["image"].shape[1], batch["scale"], cfg.as_fine(),
                                            torch.Generator().manual_seed(2))
    pos_t = pos.numpy()
    a, b = feats["img_feats_f"][pix].double(), feats["pcd_feats_f"][pts].double()
    sim = (a @ b.T).numpy()
    neg = neg.numpy()
    g, m = cfg.circle_scale, cfg.circle_margin
    rows, cols, margins, weights = [], [], [], []
    ws = (feats["img_scores"][pix] * feats["pcd_scores"][pts]).double().numpy()
    d = np.sqrt(np.clip(2 - 2 * sim, 0, None) + 1e-12)
    for c in range(len(sim)):
        if not (neg[c].any() and neg[:, c].any()):
            continue
        sp = sim[c, c]
        lp = -g * (sp - (1 - m)) * max(1 + m - sp, 0)
        for vals, store in ((sim[c][neg[c]], rows), (sim[:, c][neg[:, c]], cols)):
            ln = np.log(np.sum(np.exp(g * (vals - m) * np.clip(vals + m, 0, None))))
            store.append(np.log1p(np.exp(lp + ln)) / g)
        margins.append(d[c, c] - (d[c][neg[c]].min() + d[:, c][neg[:, c]].min()) / 2)
        weights.append(ws[c])
    desc = np.mean((np.array(rows) + np.array(cols)) / 2)
    det = np.sum(np.array(margins) * np.array(weights)) / (np.sum(weights) + 1e-6)
    assert len(margins) > 10
    assert float(out["descriptor"]) == pytest.approx(desc, rel=1e-4)
    assert float(out["detector"]) == pytest.approx(det, rel=1e-4, abs=1e-6)
    assert float(out["loss"]) == pytest.approx(desc + cfg.detector_weight * det, rel=1e-4)
    # the default form is FCGF-2D3D's circle loss on the same pairs; the detector term is shared
    from i2pbench_matchers.matr.losses import fine_loss

    want, _ = fine_loss(feats["img_feats_f"], feats["pcd_feats_f"], gt, batch["image"].shape[1], batch["scale"],
                        cfg.as_fine(), None, pairs=(pix, pts, torch.from_numpy(pos_t), torch.from_numpy(neg)))
    assert float(dist["descriptor"]) == pytest.approx(float(want), rel=1e-5)
    assert float(dist["detector"]) == pytest.approx(float(out["detector"]), rel=1e-6)
    with pytest.raises(ValueError, match="descriptor_form"):
        P2NetLossConfig(descriptor_form="cosine")


def test_loss_falls_when_overfitting_one_batch_and_reaches_the_scores(tiny_synthetic):
    """One batch, 8 steps (a quarter-size model image keeps it fast; the loss is the same): the
    loss falls through both terms and every parameter, the score path included, gets a gradient.
    Recall is not asserted: like FCGF-2D3D these dense descriptors leave the collapsed start only
    over many batches, not by fitting one."""
    terms, _ = overfit_one_batch(P2NetTask, tiny_synthetic[0] / "out", 8)
    assert terms[-1]["loss"] < 0.5 * terms[0]["loss"], terms
    assert terms[-1]["descriptor"] < terms[0]["descriptor"] and terms[-1]["detector"] != terms[0]["detector"]


def test_keypoints_by_score_then_mutual_neighbours(tmp_path):
    pair, target, _ = box_scene()
    pair = dataclasses.replace(pair, depth=target.depth)
    params = P2NetMatcher.example_params(tmp_path)
    few = P2NetMatcher(**params, num_keypoints=200).setup().match(pair)
    many = P2NetMatcher(**params, num_keypoints=5000).setup().match(pair)
    assert 0 < len(few) <= 200 and len(few) != len(many)
    assert np.all(np.diff(many.scores) <= 0)
    with pytest.raises(ValueError, match="num_keypoints must be >= 1"):
        create_matcher("p2-net", num_keypoints=0)
    with pytest.raises(ValueError, match="num_keypionts"):
        create_matcher("p2-net", num_keypionts=10)


@pytest.mark.slow
def test_the_similarity_form_stalls_where_the_distance_form_descends(tiny_synthetic):
    """Why the default descriptor form is the distance one (task.py): fitting one batch from random
    weights, P2-Net's similarity form stops at the collapsed state's loss, (4.2 + ln 256) / 10,
    with recall at chance, while FCGF-2D3D's distance form keeps descending."""
    import math

    data = tiny_synthetic[0] / "out"
    sim, _ = overfit_one_batch(P2NetTask, data, 40, params={"descriptor_form": "similarity"})
    dist, _ = overfit_one_batch(P2NetTask, data, 40)
    assert abs(sim[-1]["descriptor"] - (4.2 + math.log(256)) / 10) < 0.01, sim[-1]
    assert max(t["fine_recall"] for t in sim[-10:]) < 0.05
    assert dist[-1]["descriptor"] < 0.5 * dist[0]["descriptor"]
