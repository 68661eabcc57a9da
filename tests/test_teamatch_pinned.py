"""TeaMatch's computed values pinned: the teach losses recomputed independently, each degradation
mode, the pose subset's per-pair cap, and the ablation presets as the task applies them."""

import dataclasses

import pytest
import torch
from i2pbench_matchers.matr.train_teacher import TeacherTask
from i2pbench_matchers.teamatch.candidates import training_candidates
from i2pbench_matchers.teamatch.config import ABLATIONS, TeaMatchConfig
from i2pbench_matchers.teamatch.task import TeaMatchTask
from i2pbench_matchers.teamatch.teachability import (
    TeachabilityHeads,
    candidate_residuals,
    degrade,
    pair_concat,
    pose_subset,
    probe_confidence,
    ridge_solution,
    teach_losses,
)

SMALL = {"max_points_train": 1500}


@pytest.fixture(scope="module")
def sample(tiny_synthetic):
    """(teacher task, batch, teacher features) of one real training sample."""
    teacher = TeacherTask(tiny_synthetic[0] / "out", "cpu", dict(SMALL))
    teacher.load_state(teacher.prepare_state())
    batch = teacher.sample(1, 5)
    torch.manual_seed(0)
    model = teacher.build_model()
    with torch.no_grad():
        feats = model(*teacher.forward_inputs(batch, "cpu"))
    return teacher, batch, feats


def _by_hand(feats, batch, cand, heads, cfg, mode):
    """L_corr and SoftIR of one deterministic mode (split none: teach = meta = every candidate)."""
    z_cat, radius = pair_concat(feats, cand, batch)
    hh = heads.probes[mode](heads.phi(degrade(z_cat, mode, heads, cfg, radius, torch.Generator().manual_seed(0))))
    y = torch.sigmoid(cand["logit"] / cfg.target_temperature)
    w = ridge_solution(hh, y, cfg.ridge_lambda)
    p_meta = hh @ w.to(hh.dtype)
    l_corr = ((p_meta - y) ** 2).mean()
    resid, ok = candidate_residuals(cand, batch, cfg)
    q = torch.exp(-(resid / cfg.inlier_delta_px) ** 2)
    p = probe_confidence(p_meta, cfg.probe_output)
    soft_ir = (p[ok] * q[ok]).sum() / (p[ok].sum() + 1e-8)
    return l_corr, soft_ir


def test_teach_losses_equal_an_independent_computation_averaged_over_modes(sample):
    teacher, batch, feats = sample
    # two deterministic modes: context (coarse blocks zeroed) and image with nothing dropped
    cfg = TeaMatchConfig(losses="corr+inlier", split="none", modes="context+image", image_drop=0.0,
                         max_candidates=600)
    cand = dict(training_candidates(feats, batch, teacher.cfg, cfg, torch.Generator().manual_seed(0)))
    # an untrained teacher's candidates are all wrong (SoftIR 0); make every third one a ground-truth
    # pixel-point pair so that SoftIR lies strictly inside (0, 1)
    gt = batch["gt"]
    w = batch["image"].shape[1]
    sel = torch.arange(0, len(cand["pix"]), 3)
    k = torch.arange(len(sel)) % len(gt["pcd_corr"])
    cand["pix"], cand["pt"] = cand["pix"].clone(), cand["pt"].clone()
    cand["pix"][sel] = gt["img_corr_rc"][k, 0] * w + gt["img_corr_rc"][k, 1]
    cand["pt"][sel] = gt["pcd_corr"][k]
    torch.manual_seed(3)
    heads = TeachabilityHeads(feats["img_feats_f"].shape[1], feats["img_feats_c"].shape[1], cfg)
    with torch.no_grad():
        out = teach_losses(feats, batch, cand, heads, cfg, torch.Generator().manual_seed(0))
        per_mode = [_by_hand(feats, batch, cand, heads, cfg, m) for m in ("context", "image")]
    l_corr = torch.stack([c for c, _ in per_mode])
    soft_ir = torch.stack([s for _, s in per_mode])
    assert not torch.isclose(l_corr[0], l_corr[1])            # the modes differ, so a wrong mean shows
    assert out["teach_corr"] == pytest.approx(float(l_corr.mean()), rel=1e-5)
    assert out["teach_inlier"] == pytest.approx(float(1.0 - soft_ir.mean()), rel=1e-5)
    assert 0.0 < float(out["teach_inlier"]) < 1.0 and "teach_pose" not in out
    assert out["teach"] == pytest.approx(float(cfg.beta_corr * l_corr.mean() + cfg.beta_inlier * (1 - soft_ir.mean())),
                                         rel=1e-5)


def test_each_degradation_mode_touches_only_its_blocks():
    cfg = TeaMatchConfig()
    heads = TeachabilityHeads(32, 64, cfg)
    b = heads.blocks
    z = torch.randn(50, b["x"][1])
    g = lambda: torch.Generator().manual_seed(1)  # noqa: E731

    def changed(mode):
        d = degrade(z, mode, heads, cfg, 2.0, g())
        return {k for k, (a, e) in b.items() if not torch.equal(d[:, a:e], z[:, a:e])}, d

    blocks, d = changed("image")
    a, e = b["f_i"]
    assert blocks == {"f_i"} and int((d[:, a:e] == 0).all(0).sum()) == round(cfg.image_drop * (e - a))
    blocks, d = changed("geometry")
    assert blocks == {"f_p", "x"}
    a, e = b["x"]
    assert (d[:, a:e] - z[:, a:e]).std() == pytest.approx(cfg.geometry_xyz_noise_m / 2.0, rel=0.25)
    blocks, d = changed("context")
    assert blocks == {"c_i", "c_p"} and all((d[:, slice(*b[k])] == 0).all() for k in ("c_i", "c_p"))
    assert changed("none")[0] == set() and changed("lowrank")[0] == set()
    with pytest.raises(ValueError, match="unknown degradation mode"):
        degrade(z, "colour", heads, cfg, 2.0, g())


def test_pose_subset_caps_each_coarse_pair_to_its_share():
    pair = torch.cat([torch.full((100,), 0), torch.full((5,), 1), torch.full((50,), 2)])
    sub = pose_subset(pair, 30, "pair", torch.Generator().manual_seed(0))
    assert len(sub) == 30 and len(torch.unique(sub)) == 30
    counts = torch.bincount(pair[sub], minlength=3)
    assert counts[1] == 5 and counts[0] >= 10 and counts[2] >= 10          # share = 30 // 3 pairs = 10
    rnd = pose_subset(pair, 30, "random", torch.Generator().manual_seed(0))
    assert len(rnd) == 30 and len(torch.unique(rnd)) == 30
    assert torch.equal(pose_subset(pair, 500, "pair", torch.Generator()), torch.arange(len(pair)))   # under the cap


def test_every_ablation_preset_is_applied_and_recorded(tiny_synthetic):
    data = tiny_synthetic[0] / "out"
    default = TeaMatchConfig()
    for name, fields in ABLATIONS.items():
        task = TeaMatchTask(data, "cpu", dict(SMALL, ablation=name))
        want = dataclasses.replace(default, **fields)
        assert task.tm == want, name
        assert task.config()["ablation"] == name and task.config()["teamatch"] == dataclasses.asdict(want)
    with pytest.raises(ValueError, match="unknown ablation"):
        TeaMatchTask(data, "cpu", {"ablation": "modes=colour"})


def test_an_ablation_changes_which_losses_the_training_step_computes(sample, tiny_synthetic):
    teacher, batch, _ = sample
    data = tiny_synthetic[0] / "out"
    keys = {}
    for name in ("losses=corr", "losses=corr+inlier+pose"):
        task = TeaMatchTask(data, "cpu", dict(SMALL, ablation=name))
        task.load_state({"neighbor_limits": teacher.neighbor_limits})
        torch.manual_seed(0)
        model = task.build_model()
        with torch.no_grad():
            terms = task.loss(model(*task.forward_inputs(batch, "cpu")), batch, torch.Generator().manual_seed(0))
        keys[name] = {k for k in terms if k in ("teach_corr", "teach_inlier", "teach_pose")}
    assert keys["losses=corr"] == {"teach_corr"}
    assert {"teach_corr", "teach_inlier", "teach_pose"} <= keys["losses=corr+inlier+pose"]
