"""Predator-2D3D: presets, the bottleneck reaches the outputs, overlap labels and the balanced
losses by hand, the loss falls on one batch through every head, keypoints by score, train -> eval."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO
from helpers import overfit_one_batch
from i2pbench_matchers.fcgf2d3d.model import PRESETS as FCGF_PRESETS
from i2pbench_matchers.fcgf2d3d.model import DenseDescriptorNet
from i2pbench_matchers.matr.inputs import build_input
from i2pbench_matchers.predator2d3d.matcher import PredatorMatcher
from i2pbench_matchers.predator2d3d.model import PRESETS, PredatorNet
from i2pbench_matchers.predator2d3d.task import PredatorTask, balanced_bce, overlap_labels, predator_loss
from scenes import box_scene

from i2pbench.matcher import create_matcher


def n_params(m):
    return sum(p.numel() for p in m.parameters())


def test_presets_are_fcgf_plus_the_bottleneck_and_heads():
    for name, want in (("paper", 26_127_748), ("cpu", 3_448_980)):
        net = PredatorNet(PRESETS[name])
        assert n_params(net) == want
        extra = n_params(net) - n_params(DenseDescriptorNet(FCGF_PRESETS[name]))
        assert extra == n_params(net.bottleneck) + n_params(net.img_back) + n_params(net.pcd_back) \
            + n_params(net.img_heads) + n_params(net.pcd_heads)


def _inputs():
    pair, target, _ = box_scene()
    cfg = PRESETS["cpu"]
    inp = build_input(pair.image, pair.points[:3000], pair.intrinsics, cfg.input_config(),
                      list(cfg.default_neighbor_limits), depth=target.depth)
    b = inp.to_torch()
    return inp, (b["image"], b["feats"], b["points"], b["neighbors"], b["subsampling"], b["upsampling"])


def test_outputs_have_the_documented_shapes_and_depend_on_the_other_modality():
    inp, args = _inputs()
    torch.manual_seed(0)
    net = PredatorNet(PRESETS["cpu"]).eval()
    with torch.no_grad():
        out = net(*args, 2)
        n = len(inp.points[0])
        assert out["img_feats_f"].shape == (120 * 160, 64) and out["pcd_feats_f"].shape == (n, 64)
        for k, size in (("img_overlap", 120 * 160), ("img_match", 120 * 160), ("pcd_overlap", n), ("pcd_match", n)):
            assert out[k].shape == (size,)
        # the cross-attention: the image outputs change when only the cloud's features change
        other = list(args)
        other[1] = args[1] * 2.0
        moved = net(*other, 2)
    assert not torch.allclose(out["img_feats_f"], moved["img_feats_f"])
    assert not torch.allclose(out["img_overlap"], moved["img_overlap"])


def test_overlap_labels_and_the_balanced_bce_by_hand():
    img = np.array([[0, 0, 1.0], [0, 0, 0], [1, 0, 2.0], [0, 0, 3.0]])     # pixel 1 has no depth
    cloud = np.array([[0, 0.02, 1.0], [1, 0, 2.1], [5, 5, 5.0]])
    pix, pts = overlap_labels(img, cloud, 0.0375)
    assert pix.tolist() == [1, 0, 0, 0] and pts.tolist() == [1, 0, 0]
    logits = torch.tensor([2.0, -1.0, 0.5, 0.0])
    labels = torch.tensor([1.0, 0.0, 0.0, 0.0])
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    assert float(balanced_bce(logits, labels)) == pytest.approx(float(0.5 * bce[0] + 0.5 * bce[1:].mean()))
    assert float(balanced_bce(logits, torch.ones(4))) == pytest.approx(float(
        torch.nn.functional.binary_cross_entropy_with_logits(logits, torch.ones(4))))


def test_loss_falls_when_overfitting_one_batch_through_every_head(tiny_synthetic):
    # the matchability gate off: every term trains from the first step (every parameter: a gradient)
    terms, model = overfit_one_batch(PredatorTask, tiny_synthetic[0] / "out", 10, params={"matchability_gate_recall": 0})
    assert terms[-1]["skipped_terms"] == 0 and all(t["matchability_on"] == 1 for t in terms)
    assert terms[-1]["loss"] < 0.7 * terms[0]["loss"], (terms[0], terms[-1])
    assert terms[-1]["overlap"] < terms[0]["overlap"]


def test_keypoints_by_score_then_mutual_neighbours(tmp_path):
    pair, target, _ = box_scene()
    pair = dataclasses.replace(pair, depth=target.depth)
    params = PredatorMatcher.example_params(tmp_path)
    few = PredatorMatcher(**params, num_keypoints=200).setup().match(pair)
    many = PredatorMatcher(**params, num_keypoints=5000).setup().match(pair)
    assert 0 < len(few) <= 200 and len(few) != len(many)
    assert np.all(np.diff(many.scores) <= 0)
    with pytest.raises(ValueError, match="num_keypoints must be >= 1"):
        create_matcher("predator-2d3d", num_keypoints=0)
    with pytest.raises(ValueError, match="num_keypionts"):
        create_matcher("predator-2d3d", num_keypionts=10)


def test_train_then_evaluate_through_the_harness(tiny_synthetic, tmp_path, capsys):
    data = tiny_synthetic[0] / "out"
    cmd = [sys.executable, "-m", "i2pbench.cli", "train", "predator-2d3d", "--data", str(data), "--out",
           str(tmp_path / "run"), "--param", "max_points_train=1500", "--param", "max_points_test=1500",
           "--param", "image_hw=120,160", "--workers", "0", "--threads", "1", "--val-pairs", "0", "--max-steps", "2"]
    tr = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert tr.returncode == 0, tr.stdout + tr.stderr
    log = (tmp_path / "run" / "train_log.csv").read_text().splitlines()[0].split(",")
    assert {"descriptor", "overlap", "matchability"} <= set(log)
    # the loss-term gradient probe on the run: the descriptor loss never reaches the score heads,
    # the score losses do; a run.json that no longer describes the checkpoint is refused
    from i2pbench_matchers.loss_gradients import main as probe

    assert probe(["--run", str(tmp_path / "run"), "--samples", "1"]) == 0
    rows = {line.split("|")[1].strip(): [float(x) for x in line.split("|")[2:5]]
            for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "\\|g\\|" not in line}
    assert set(rows) >= {"img_backbone", "pcd_backbone", "bottleneck", "img_heads", "pcd_heads"}
    assert rows["img_heads"][0] == 0.0 and rows["img_heads"][1] > 0 and rows["pcd_heads"][2] > 0
    assert all(v[0] > 0 for k, v in rows.items() if k.endswith("backbone"))
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    meta["config"]["loss"]["overlap_weight"] = 2.0
    (tmp_path / "run" / "run.json").write_text(json.dumps(meta))
    with pytest.raises(SystemExit) as exc:
        probe(["--run", str(tmp_path / "run")])
    assert exc.value.code == 2 and "differs from the checkpoint" in capsys.readouterr().err
    meta["config"]["loss"]["overlap_weight"] = 1.0
    (tmp_path / "run" / "run.json").write_text(json.dumps(meta))
    ev = subprocess.run([sys.executable, "-m", "i2pbench.cli", "eval", "--matcher", "predator-2d3d", "--checkpoint",
                         str(tmp_path / "run" / "model.pt"), "--data", str(data), "--out", str(tmp_path / "ev")],
                        capture_output=True, text=True, cwd=REPO, timeout=600)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    run = json.loads((tmp_path / "ev" / "occlusion-0.00" / "run.json").read_text())
    assert run["config"]["matcher"]["name"] == "predator-2d3d"
    assert not list((tmp_path / "ev" / "occlusion-0.00" / "predictions").glob("*.error.json"))


def test_matchability_counts_only_once_the_sample_recall_passes_the_gate(tiny_synthetic):
    """Predator's schedule: the saliency (matchability) loss joins once the descriptors are decent."""
    task = PredatorTask(tiny_synthetic[0] / "out", "cpu", {"max_points_train": 2000, "image_hw": (120, 160)})
    task.load_state(task.prepare_state())
    batch = task.sample(0, seed=5)
    torch.manual_seed(0)
    feats = task.build_model()(*task.forward_inputs(batch, "cpu"))
    for gate, on in ((0.0, True), (0.3, False), (1.0, False), (-1.0, True)):
        cfg = dataclasses.replace(task.loss_cfg, matchability_gate_recall=gate)
        t = {k: v.detach() for k, v in predator_loss(feats, batch, cfg, torch.Generator().manual_seed(1)).items()}
        assert float(t["fine_recall"]) < 0.3            # random weights: the nearest descriptor is rarely right
        want = t["descriptor"] + t["overlap"] + (t["matchability"] if on else 0.0)
        assert float(t["loss"]) == pytest.approx(float(want)) and float(t["matchability_on"]) == float(on)
        assert float(t["matchability"]) > 0             # computed and logged either way
    assert task.loss_cfg.matchability_gate_recall == 0.3
    # a run saved before the gate resumes with the term always on, as it trained
    assert PredatorTask.legacy_config_values == {("loss", "matchability_gate_recall"): 0.0}
