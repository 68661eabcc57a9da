"""TeaMatch (TEAMATCH.md): the regulariser's parts and its contract with the teacher."""

import numpy as np
import pytest
import torch
from i2pbench_matchers.matr.train_teacher import TeacherTask
from i2pbench_matchers.teamatch.candidates import training_candidates
from i2pbench_matchers.teamatch.config import TeaMatchConfig
from i2pbench_matchers.teamatch.task import TeaMatchTask
from i2pbench_matchers.teamatch.teachability import lowrank_projection, ridge_solution, teach_meta_split

SMALL = {"max_points_train": 1500}


@pytest.fixture(scope="module")
def tasks(tiny_synthetic):
    data = tiny_synthetic[0] / "out"
    teacher = TeacherTask(data, "cpu", dict(SMALL))
    state = teacher.prepare_state()
    teacher.load_state(state)
    return data, teacher, state


def _grads(task, batch, seed=0):
    torch.manual_seed(11)
    model = task.build_model()
    feats = model(*task.forward_inputs(batch, "cpu"))
    terms = task.loss(feats, batch, torch.Generator().manual_seed(seed))
    terms["loss"].backward()
    net = model.teacher if hasattr(model, "teacher") else model
    return {k: p.grad.clone() for k, p in net.named_parameters()}, terms


def test_lambda_zero_gives_the_plain_teacher_gradients(tasks):
    data, teacher, state = tasks
    tm = TeaMatchTask(data, "cpu", dict(SMALL, lambda_t=0.0))
    tm.load_state(state)
    batch = teacher.sample(0, 3)
    g_teacher, _ = _grads(teacher, batch)
    g_tm, terms = _grads(tm, batch)
    assert g_teacher.keys() == g_tm.keys()
    assert all(torch.equal(g_teacher[k], g_tm[k]) for k in g_teacher)
    assert "teach" not in terms


def test_full_teamatch_loss_has_every_part_and_reaches_the_teacher(tasks):
    data, teacher, state = tasks
    tm = TeaMatchTask(data, "cpu", dict(SMALL))
    tm.load_state(state)
    batch = teacher.sample(0, 3)
    g_tm, terms = _grads(tm, batch)
    for k in ("teach", "teach_corr", "teach_inlier", "teach_pose"):
        assert k in terms and torch.isfinite(terms[k]), k
    g_teacher, _ = _grads(teacher, batch)
    assert any(not torch.equal(g_teacher[k], g_tm[k]) for k in g_teacher)   # the regulariser changes them
    assert 0 < float(terms["candidates"]) <= TeaMatchConfig().max_candidates


def test_ridge_equals_lstsq_on_the_augmented_system():
    g = torch.Generator().manual_seed(0)
    h = torch.randn(50, 16, generator=g, dtype=torch.float64)
    y = torch.rand(50, generator=g, dtype=torch.float64)
    lam = 1e-2
    w = ridge_solution(h, y, lam).numpy()
    a = np.vstack([h.numpy(), np.sqrt(lam) * np.eye(16)])
    b = np.concatenate([y.numpy(), np.zeros(16)])
    assert np.allclose(w, np.linalg.lstsq(a, b, rcond=None)[0], atol=1e-10)


def test_probe_output_carries_gradient_into_the_representation_and_none_through_w_star():
    g = torch.Generator().manual_seed(1)
    z = torch.randn(80, 32, generator=g, requires_grad=True)
    probe = torch.nn.Linear(32, 16, bias=False)
    h = probe(z)
    y = torch.rand(80, generator=g)
    w = ridge_solution(h[:40], y[:40], 1e-2)
    assert not w.requires_grad                         # W* is detached
    p = h[40:] @ w.float()
    ((p - y[40:]) ** 2).mean().backward()
    assert z.grad[40:].abs().sum() > 0                 # the meta rows' representations get gradient
    assert z.grad[:40].abs().sum() == 0                # ... and nothing flows back through the fit


def test_patch_split_keeps_coarse_pairs_whole_and_random_does_not():
    pair = torch.arange(40).repeat_interleave(25)      # 40 coarse pairs x 25 candidates
    teach, meta = teach_meta_split(pair, "patch", 0.5, torch.Generator().manual_seed(0))
    assert torch.all(teach ^ meta)
    for p in range(40):
        side = teach[pair == p]
        assert bool(side.all()) or not bool(side.any())
    assert 15 <= int(teach.sum()) // 25 <= 25
    teach_r, _ = teach_meta_split(pair, "random", 0.5, torch.Generator().manual_seed(0))
    mixed = sum(1 for p in range(40) if 0 < int(teach_r[pair == p].sum()) < 25)
    assert mixed > 30
    t_n, m_n = teach_meta_split(pair, "none", 0.5, torch.Generator().manual_seed(0))
    assert t_n.all() and m_n.all()


def test_lowrank_projection_has_the_bottleneck_rank():
    z = torch.randn(100, 64)
    zp = lowrank_projection(z, 16, torch.Generator().manual_seed(0))
    assert int(torch.linalg.matrix_rank(zp)) == 16


def test_candidates_follow_the_coarse_pairs(tasks):
    data, teacher, state = tasks
    batch = teacher.sample(1, 5)
    torch.manual_seed(0)
    model = teacher.build_model()
    with torch.no_grad():
        feats = model(*teacher.forward_inputs(batch, "cpu"))
    cfg = TeaMatchConfig(max_candidates=1000)
    cand = training_candidates(feats, batch, teacher.cfg, cfg, torch.Generator().manual_seed(0))
    assert 0 < len(cand["pix"]) <= 1000
    # every candidate point belongs to its coarse pair's point patch
    knn = batch["pcd_knn_indices"][cand["pcd_node"]]
    assert bool((knn == cand["pt"][:, None]).any(1).all())
    # at most fine_topk candidates per (pair, pixel)
    key = cand["pair"] * 10**7 + cand["pix"]
    assert int(torch.unique(key, return_counts=True)[1].max()) <= cfg.fine_topk


def test_export_loads_into_the_teacher_with_identical_outputs(tasks, tmp_path):
    from i2pbench_matchers.matr.model import MATR
    from i2pbench_matchers.matr.teacher import TeacherMatcher, load_checkpoint
    from i2pbench_matchers.teamatch.task import TeaMatchMatcher

    from i2pbench.loader import PreparedPairs

    data, teacher, state = tasks
    tm = TeaMatchTask(data, "cpu", dict(SMALL, max_points_test=1500))
    tm.load_state(state)
    torch.manual_seed(0)
    model = tm.build_model()
    path = tmp_path / "tm.pt"
    torch.save(tm.export(model), path)
    loaded, ckpt = load_checkpoint(path)
    assert not any(k.startswith("heads") for k in ckpt["model"])
    assert sum(p.numel() for p in loaded.parameters()) == sum(p.numel() for p in MATR(tm.cfg).parameters())
    pairs = PreparedPairs(data, "test", depth_to_matcher=True)
    pair, _ = pairs.load(0)
    a = TeacherMatcher(checkpoint=str(path)).setup("cpu").match(pair)
    b = TeaMatchMatcher(checkpoint=str(path)).setup("cpu").match(pair)
    assert np.array_equal(a.pixels, b.pixels) and np.array_equal(a.points, b.points)
    assert np.array_equal(a.scores, b.scores)
    # the training model holds the heads; the export is exactly its teacher, nothing more or less
    trained = model.state_dict()
    assert any(k.startswith("heads.") for k in trained)
    assert set(ckpt["model"]) == {k[len("teacher."):] for k in trained if k.startswith("teacher.")}
    assert all(torch.equal(ckpt["model"][k], trained[f"teacher.{k}"]) for k in ckpt["model"])


def test_corrected_readings_give_the_regulariser_a_signal(real_mini):
    """On a barely trained teacher (the shipped 654-step mini checkpoint): the centred logit's targets vary ~100x
    more than the literal cos / 0.1's, the candidates are mostly the teacher's own pairs, p spreads
    more, and each term has a gradient on the teacher."""
    from i2pbench_matchers.teamatch.diagnose import diagnose

    ckpt = str(__import__("conftest").REPO / "checkpoints" / "teacher-cpu-7scenes-mini.pt")
    # the pose gate off: this 654-step teacher registers nothing (RR 0), so its RANSAC start is a
    # chance consensus and the default gate rightly cuts L_pose (checked at the end)
    fixed = diagnose(ckpt, str(real_mini.out), 1, {"pose_min_inlier_ratio": 0.0}, threads=1)[0]
    literal = diagnose(ckpt, str(real_mini.out), 1, {"ablation": "reading=literal"}, threads=1)[0]
    assert fixed["target_var"] > 100 * literal["target_var"] and fixed["target_var"] > 1e-4
    assert fixed["in_gt_pair_share"] < 0.6 < 0.9 < literal["in_gt_pair_share"]
    # every term reaches the teacher (a random teacher has no inlier candidates, q = 0, so the
    # SoftIR term is flat there: this needs a trained one)
    for term in ("corr", "inlier", "pose"):
        assert fixed[f"grad_{term}"] > 1e-4, (term, fixed)
    assert fixed["p_std"] > 1.5 * literal["p_std"]
    for key in ("r2", "softir", "mean_q"):
        assert np.isfinite(fixed[key])
    gated = diagnose(ckpt, str(real_mini.out), 1, {}, threads=1)[0]
    assert gated["pose_gated"] == 1 and gated["grad_pose"] == 0.0
    assert gated["grad_corr"] == pytest.approx(fixed["grad_corr"]) and gated["grad_inlier"] > 1e-4


def test_clamped_probe_confidence_keeps_a_preference():
    """A probe that recovers y in (0.1, 0.9) well: clamp keeps p's spread (and its order), the
    literal sigmoid squeezes it into [0.52, 0.71]."""
    from i2pbench_matchers.teamatch.teachability import probe_confidence

    g = torch.Generator().manual_seed(0)
    h = torch.cat([torch.randn(400, 15, generator=g, dtype=torch.float64), torch.ones(400, 1, dtype=torch.float64)], 1)
    direction = torch.nn.functional.normalize(torch.randn(15, generator=g, dtype=torch.float64), dim=0)
    y = (0.5 + 0.15 * h[:, :15] @ direction).clamp(0.05, 0.95)      # a preference the probe can express
    w = ridge_solution(h[:200], y[:200], 1e-2)
    p_meta = h[200:] @ w
    clamp, sig = probe_confidence(p_meta, "clamp"), probe_confidence(p_meta, "sigmoid")
    assert clamp.std() > 0.1 and sig.std() < 0.04 and clamp.std() > 3 * sig.std()
    assert torch.corrcoef(torch.stack([clamp, y[200:]]))[0, 1] > 0.95
    assert float(sig.min()) > 0.5 and float(sig.max()) < 0.74


def _pose_case(inlier_share: float, n: int = 400, seed: int = 0):
    """A hand-built pose subset: ``n`` candidates in a 640x480 image, ``inlier_share`` of them the
    exact projections of their points under the ground-truth pose, the rest random pixels."""
    g = np.random.default_rng(seed)
    k = torch.tensor([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]], dtype=torch.float64)
    z = g.uniform(1.0, 4.0, n)
    cam = np.stack([g.uniform(-0.5, 0.5, n) * z, g.uniform(-0.4, 0.4, n) * z, z], 1)   # inside the view
    xy = cam[:, :2] / cam[:, 2:] * 585.0 + [320, 240]
    outlier = np.arange(n) >= int(round(inlier_share * n))
    xy[outlier] = np.stack([g.uniform(0, 639, outlier.sum()), g.uniform(0, 479, outlier.sum())], 1)
    xy = np.clip(np.round(xy), 0, [639, 479]).astype(np.int64)
    cand = {"pix": torch.as_tensor(xy[:, 1] * 640 + xy[:, 0]), "pt": torch.arange(n),
            "pair": torch.as_tensor(np.arange(n) % 8)}
    batch = {"image": torch.zeros(480, 640, 3), "points": [torch.as_tensor(cam, dtype=torch.float32)],
             "scale": 1.0, "gt": {"intrinsics": k, "cam_from_cloud": torch.eye(4, dtype=torch.float64)}}
    return cand, batch


@pytest.mark.parametrize("share, gated", [(0.0, True), (0.6, False)])
def test_pose_gate_cuts_l_pose_from_a_chance_ransac_start_only(share, gated):
    """Random candidates (no correct correspondence in the subset): L_pose is still computed (logged)
    but gives p no gradient. With 60 % correct ones the gradient flows. With the gate off (0) the
    chance start keeps its gradient."""
    from i2pbench_matchers.teamatch.teachability import _pose_setup, _pose_term

    cand, batch = _pose_case(share)
    meta = torch.ones(len(cand["pix"]), dtype=torch.bool)
    for ratio, want in ((0.1, gated), (0.0, False)):
        cfg = TeaMatchConfig(pose_min_inlier_ratio=ratio, pose_max_candidates=400)
        true = torch.arange(len(meta)) < int(round(share * len(meta)))   # the exact projections
        setup = _pose_setup(cand, meta, batch, cfg, torch.Generator().manual_seed(0), true)
        assert setup["gated"] is want, (share, ratio)
        p = torch.full((len(cand["pix"]),), 0.5, requires_grad=True)
        loss = _pose_term(p, setup, batch, cfg)
        assert torch.isfinite(loss)
        if want:
            assert not loss.requires_grad
        else:
            (grad,) = torch.autograd.grad(loss, p)
            assert float(grad.abs().sum()) > 0
    if share > 0:   # weight on the true correspondences only: L_pose near 0 from that start
        p = (torch.arange(400) < int(share * 400)).float()
        assert float(_pose_term(p, setup, batch, cfg)) < 0.01


def test_pose_gate_is_logged_and_bounds_the_from_scratch_pose_gradient(tasks):
    """On a freshly initialised teacher the full loss logs whether L_pose was gated, and where it
    was, the teacher's gradient is that of the other terms alone (the run does not stall on L_pose)."""
    from i2pbench_matchers.teamatch.diagnose import diagnose

    data, _, _ = tasks
    row = diagnose("scratch", str(data), 1, dict(SMALL), threads=1, seed=1)[0]
    # an untrained teacher's pose subset holds (almost) no correct correspondence: the gate is shut
    assert row["grad_task"] > 0 and row["pose_gated"] == 1 and row["grad_pose"] == 0.0
    with pytest.raises(ValueError, match="pose_min_inlier_ratio"):
        TeaMatchConfig(pose_min_inlier_ratio=1.5).validate()
