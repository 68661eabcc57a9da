"""FCGF-2D3D: shapes on a real-geometry input, mutual nearest neighbours against brute force, the loss
overfits one batch, the published widths, typed parameters, and the train -> eval path."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO
from helpers import overfit_one_batch
from i2pbench_matchers.fcgf2d3d.matcher import FCGFMatcher
from i2pbench_matchers.fcgf2d3d.matching import grid_pixels, mutual_nearest
from i2pbench_matchers.fcgf2d3d.model import PRESETS, DenseDescriptorNet
from i2pbench_matchers.fcgf2d3d.task import FCGFTask
from i2pbench_matchers.matr.inputs import build_input
from i2pbench_matchers.matr.model import MATR
from i2pbench_matchers.matr.model import preset as teacher_preset
from scenes import box_scene

from i2pbench.matcher import create_matcher


def n_params(m):
    return sum(p.numel() for p in m.parameters())


def test_presets_have_the_documented_parameter_counts():
    assert n_params(DenseDescriptorNet(PRESETS["paper"])) == 23_664_256       # 2D3D-MATR paper backbones
    cpu = n_params(DenseDescriptorNet(PRESETS["cpu"]))
    assert cpu == 3_250_480
    assert abs(cpu / n_params(MATR(teacher_preset("cpu"))) - 1) < 0.1         # comparable to the teacher cpu preset
    assert PRESETS["cpu"].image_hw == teacher_preset("cpu").image_hw


def test_forward_gives_unit_descriptors_of_the_documented_shapes():
    pair, target, _ = box_scene()
    cfg = PRESETS["cpu"]
    inp = build_input(pair.image, pair.points[:3000], pair.intrinsics, cfg.input_config(), list(cfg.default_neighbor_limits),
                      depth=target.depth)
    b = inp.to_torch()
    torch.manual_seed(0)
    model = DenseDescriptorNet(cfg).eval()
    with torch.no_grad():
        full = model(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"], 1)
        half = model(b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"], 2)
    h, w = inp.image.shape
    assert (h, w) == (240, 320)
    assert full["img_feats_f"].shape == (h * w, 64) and half["img_feats_f"].shape == (h * w // 4, 64)
    assert full["pcd_feats_f"].shape == (len(inp.points[0]), 64)
    for t in (full["img_feats_f"], full["pcd_feats_f"]):
        assert torch.allclose(t.norm(dim=1), torch.ones(len(t)), atol=1e-5)
    # stride 2 is the full map at even rows and columns (what inference relies on)
    grid = full["img_feats_f"].reshape(h, w, -1)[::2, ::2].reshape(-1, 64)
    assert torch.allclose(grid, half["img_feats_f"], atol=1e-5)


def test_mutual_nearest_equals_brute_force_across_chunks():
    g = torch.Generator().manual_seed(0)
    a = torch.nn.functional.normalize(torch.randn(301, 8, generator=g), dim=1)
    b = torch.nn.functional.normalize(torch.randn(97, 8, generator=g), dim=1)
    i, j, s = mutual_nearest(a, b, chunk=64)
    sim = a @ b.T
    rb, cb = sim.argmax(1), sim.argmax(0)
    want = {(int(p), int(rb[p])) for p in range(len(a)) if int(cb[rb[p]]) == p}
    assert {(int(x), int(y)) for x, y in zip(i, j)} == want and len(want) > 10
    assert torch.all(s[:-1] >= s[1:]) and torch.allclose(s, sim[i, j])


def test_grid_pixels_keep_only_patches_with_depth():
    valid = np.zeros(24 * 32, bool)
    valid[0] = valid[33] = True                     # patch (0, 0) and patch (1, 1)
    idx = grid_pixels(240, 320, 2, valid, (24, 32))
    rows, cols = (idx // 160) * 2, (idx % 160) * 2
    patch = (rows // 10) * 32 + cols // 10
    assert set(patch.tolist()) == {0, 33} and len(idx) == 2 * 25
    assert len(grid_pixels(240, 320, 2, None, (24, 32))) == 120 * 160


def test_descriptor_loss_falls_when_overfitting_one_batch(tiny_synthetic):
    terms, _ = overfit_one_batch(FCGFTask, tiny_synthetic[0] / "out", 8)   # the fall comes in the first ~4 steps
    assert terms[-1]["skipped_terms"] == 0
    assert terms[-1]["loss"] < 0.5 * terms[0]["loss"], terms


def test_typed_parameters_refuse_a_typo_before_any_work(tiny_synthetic):
    with pytest.raises(ValueError, match="num_corespondences"):
        create_matcher("fcgf-2d3d", num_corespondences=10)
    with pytest.raises(ValueError, match="coarse_weight"):          # a teacher loss field is not this loss's
        FCGFTask(tiny_synthetic[0] / "out", "cpu", {"coarse_weight": 1.0})
    with pytest.raises(ValueError, match="must be >= 0"):
        create_matcher("fcgf-2d3d", num_correspondences=-1)


def test_refuses_a_teacher_checkpoint_naming_the_file(tmp_path):
    from i2pbench_matchers.matr.teacher import TeacherMatcher

    path = TeacherMatcher.example_params(tmp_path)["checkpoint"]
    with pytest.raises(ValueError, match="i2pbench-teacher-1.*i2pbench-fcgf-2d3d-1"):
        FCGFMatcher(checkpoint=path).setup()


def test_num_correspondences_caps_the_output(tmp_path):
    pair, target, _ = box_scene()
    pair = pair.__class__(pair.pair_id, pair.scene, pair.image, pair.intrinsics, pair.points, target.depth, pair.seed)
    params = FCGFMatcher.example_params(tmp_path)
    every = FCGFMatcher(**params, num_correspondences=0).setup().match(pair)
    cap = len(every) // 2
    few = FCGFMatcher(**params, num_correspondences=cap).setup().match(pair)
    assert len(few) == cap > 0
    assert np.array_equal(few.pixels, every.pixels[:cap]) and np.all(np.diff(every.scores) <= 0)


def test_train_then_evaluate_through_the_harness(tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    cmd = [sys.executable, "-m", "i2pbench.cli", "train", "fcgf-2d3d", "--data", str(data), "--out",
           str(tmp_path / "run"), "--preset", "cpu", "--param", "max_points_train=1500", "--param",
           "max_points_test=1500", "--param", "image_hw=120,160", "--workers", "0", "--threads", "1", "--val-pairs", "1", "--val-every", "1",
           "--max-steps", "2", "--checkpoint-every", "1"]
    tr = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert tr.returncode == 0, tr.stdout + tr.stderr
    ck = torch.load(tmp_path / "run" / "model.pt", weights_only=True)
    assert ck["format"] == "i2pbench-fcgf-2d3d-1" and ck["config"]["descriptor_dim"] == 64
    ev = subprocess.run([sys.executable, "-m", "i2pbench.cli", "eval", "--matcher", "fcgf-2d3d", "--checkpoint",
                         str(tmp_path / "run" / "model.pt"), "--data", str(data), "--out", str(tmp_path / "ev")],
                        capture_output=True, text=True, cwd=REPO, timeout=600)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    run = json.loads((tmp_path / "ev" / "occlusion-0.00" / "run.json").read_text())
    assert run["config"]["matcher"]["name"] == "fcgf-2d3d" and run["query_depth"] is True
    assert not list((tmp_path / "ev" / "occlusion-0.00" / "predictions").glob("*.error.json"))


def test_mutual_nearest_breaks_ties_by_the_first_index_as_argmax():
    g = torch.Generator().manual_seed(1)
    base = torch.nn.functional.normalize(torch.randn(40, 8, generator=g), dim=1)
    a = torch.cat([base, base[:25]])        # pixels 40-64 repeat pixels 0-24: every column max is tied
    b = torch.cat([base[:30], base[:10]])   # points 30-39 repeat points 0-9: every row max is tied
    i, j, _ = mutual_nearest(a, b, chunk=16)
    sim = a @ b.T
    rb, cb = sim.argmax(1), sim.argmax(0)
    want = {(int(p), int(rb[p])) for p in range(len(a)) if int(cb[rb[p]]) == p}
    assert {(int(x), int(y)) for x, y in zip(i, j)} == want
    assert want == {(p, p) for p in range(30)}      # the first copy of each tied pixel and point


def test_mutual_nearest_refuses_non_finite_descriptors():
    a = torch.ones(4, 3)
    a[2, 1] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        mutual_nearest(a, torch.ones(5, 3))
