"""The teacher plug-in end to end: the inference path equals the reference fixture, official-style
checkpoints load through ``--checkpoint``, and training resumes bit-for-bit."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, cli, free_port
from i2pbench_matchers.matr.inputs import MATRInput, gray_image, image_node_masks, scaled_intrinsics
from i2pbench_matchers.matr.model import PRESETS
from i2pbench_matchers.matr.pyramid import build_pyramid
from i2pbench_matchers.matr.teacher import TeacherMatcher, load_checkpoint, match_input

from i2pbench.patches import point_patches
from i2pbench.types import Intrinsics, Pair


def _fixture_input(inp, out) -> MATRInput:
    levels = [out[f"gp_points_{i}"] for i in range(4)]   # the reference's subsample order (README)
    limits = inp["neighbor_limits"].tolist()
    gp = build_pyramid(inp["points"], limits, levels=levels)
    pp = point_patches(inp["points"], levels[-1])
    k = inp["intrinsics"].astype(np.float64)
    return MATRInput(inp["image"], inp["depth"], Intrinsics.from_matrix(k), 1, gp.points, gp.neighbors,
                     gp.subsampling, gp.upsampling, image_node_masks(inp["depth"], (24, 32)), pp.mask,
                     pp.knn_indices, pp.knn_mask)


def test_patch_masks_equal_the_reference(matr_fixture):
    _, inp, out = matr_fixture
    x = _fixture_input(inp, out)
    assert np.array_equal(x.img_node_mask, out["img_node_masks"])
    assert np.array_equal(x.pcd_node_mask, out["pcd_node_masks"])


def test_inference_path_equals_the_reference(matr_fixture, tmp_path):
    sd, inp, out = matr_fixture
    path = tmp_path / "official.pth"
    torch.save({"model": sd}, path)                        # an official checkpoint holds only this
    model, _ = load_checkpoint(path, "fixture")
    res = match_input(model, _fixture_input(inp, out), coarse_k=5, coarse_threshold=0.85, fine_k=2, fine_threshold=0.5)
    gh = res["patch_pairs"]
    assert np.array_equal(gh[:, 0], out["img_node_corr_indices"]) and np.array_equal(gh[:, 1], out["pcd_node_corr_indices"])
    # the fixture's low-threshold fine evaluation (k = 2, s > 0.5): same pairs, pixels as (x, y)
    want_idx = out["fine_low_img_corr_indices"]
    assert np.array_equal(res["point_indices"], out["fine_low_pcd_corr_indices"])
    assert np.array_equal(res["pixels_xy"], np.stack([want_idx % 640, want_idx // 640], 1).astype(np.float32))
    assert np.abs(res["scores"] - out["fine_low_corr_scores"]).max() < 1e-5


def test_strict_loading_names_the_mismatch(matr_fixture, tmp_path):
    sd, _, _ = matr_fixture
    path = tmp_path / "official.pth"
    torch.save({"model": sd}, path)
    with pytest.raises(ValueError, match="does not fit"):
        load_checkpoint(path, "paper")
    (tmp_path / "broken.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="broken.pth"):
        load_checkpoint(tmp_path / "broken.pth")


def test_plugin_matches_an_rgb_pair(matr_fixture, tmp_path):
    sd, inp, out = matr_fixture
    path = tmp_path / "official.pth"
    torch.save({"model": sd}, path)
    gray = np.clip(np.round((inp["image"] + inp["image_mean"]) * 255), 0, 255).astype(np.uint8)
    rgb = np.repeat(gray[..., None], 3, axis=2)         # R = G = B: the gray weights sum to 1
    assert np.abs(gray_image(rgb) - inp["image"]).max() < 2.5 / 255
    k = inp["intrinsics"].astype(np.float64)
    pair = Pair("fixture", "redkitchen", rgb, Intrinsics.from_matrix(k), inp["points"], inp["depth"], seed=1)
    m = TeacherMatcher(checkpoint=str(path), preset="fixture", neighbor_limits=",".join(map(str, inp["neighbor_limits"])),
                       coarse_k=5, coarse_threshold=0.85, fine_k=2, fine_threshold=0.5).setup("cpu")
    corr = m.match(pair).check()
    assert len(corr) > 100
    assert np.all((corr.pixels >= 0) & (corr.pixels < [640, 480]))
    assert np.isin(corr.points.view("V12"), inp["points"].view("V12")).all()   # points come from the input cloud
    assert corr.extras["patch_pairs"].shape[1] == 2
    with pytest.raises(ValueError, match="query depth"):
        m.match(Pair("x", "s", rgb, pair.intrinsics, inp["points"], None))


def test_scaled_intrinsics_pixel_centres():
    k = scaled_intrinsics(Intrinsics(585.0, 585.0, 320.0, 240.0), 2)
    # full-resolution pixel centre 2u' + 0.5 projects like low-resolution pixel u'
    assert k.fx == 292.5 and k.cx == (320.0 + 0.5) / 2 - 0.5 and (k.width, k.height) == (320, 240)


# the cpu preset at a quarter of its image area and 1,500 points: what these tests check (resume,
# precision, budgets, signals, DDP) does not depend on the size, and a step costs ~4x less
SMALL_RUN = ["--preset", "cpu", "--param", "max_points_train=1500", "--param", "max_points_test=1500",
             "--param", "image_hw=120,160", "--workers", "0", "--threads", "1", "--val-pairs", "0"]


def _train(data, out, *extra):
    """``i2pbench train teacher`` in this process (tests/conftest.py: cli)."""
    return cli("train", "teacher", "--data", data, "--out", out, *SMALL_RUN, "--checkpoint-every", "1", *extra)


def test_resume_continues_bit_for_bit(tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    a = _train(data, tmp_path / "a", "--max-steps", "3")
    assert a.returncode == 0, a.stdout + a.stderr
    b = _train(data, tmp_path / "b", "--max-steps", "2")
    assert b.returncode == 0, b.stdout + b.stderr
    again = _train(data, tmp_path / "b", "--max-steps", "3")
    assert again.returncode == 2 and "--resume" in again.stdout
    b2 = _train(data, tmp_path / "b", "--max-steps", "3", "--resume")
    assert b2.returncode == 0, b2.stdout + b2.stderr
    sa = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    sb = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    assert sa["step"] == sb["step"] == 3
    assert all(torch.equal(sa["model"][k], sb["model"][k]) for k in sa["model"])
    assert sa["state"]["neighbor_limits"] == sb["state"]["neighbor_limits"]
    la = (tmp_path / "a" / "train_log.csv").read_text().splitlines()
    lb = (tmp_path / "b" / "train_log.csv").read_text().splitlines()
    strip = [",".join(r.split(",")[:-1]) for r in la], [",".join(r.split(",")[:-1]) for r in lb]  # minus time_s
    assert strip[0] == strip[1] and len(la) == 4
    # the exported model evaluates through the harness as the `teacher` plug-in
    ev = cli("eval", "--matcher", "teacher", "--checkpoint", tmp_path / "a" / "model.pt", "--data", data,
             "--out", tmp_path / "ev")
    assert ev.returncode == 0, ev.stdout + ev.stderr
    run = json.loads((tmp_path / "ev" / "occlusion-0.00" / "run.json").read_text())
    assert run["query_depth"] is True and run["config"]["matcher"]["name"] == "teacher"
    assert not list((tmp_path / "ev" / "occlusion-0.00" / "predictions").glob("*.error.json"))


def test_two_processes_follow_the_single_process_run(tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    single = _train(data, tmp_path / "one", "--max-steps", "2", "--batch", "2")
    assert single.returncode == 0, single.stdout + single.stderr
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(free_port()),
           "-m", "i2pbench.cli", "train", "teacher", "--data", str(data), "--out", str(tmp_path / "two"), *SMALL_RUN,
           "--checkpoint-every", "1", "--max-steps", "2", "--batch", "2"]
    ddp = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert ddp.returncode == 0, ddp.stdout + ddp.stderr
    assert json.loads((tmp_path / "two" / "run.json").read_text())["world_size"] == 2
    from i2pbench.training import read_log

    one, two = read_log(tmp_path / "one" / "train_log.csv"), read_log(tmp_path / "two" / "train_log.csv")
    assert len(one) == len(two) == 2
    for r1, r2 in zip(one, two):
        for k in ("loss", "coarse", "fine"):
            assert abs(r1[k] - r2[k]) <= 1e-4 * max(1.0, abs(r1[k])), (k, r1[k], r2[k])
    s1 = torch.load(tmp_path / "one" / "model.pt", weights_only=False)["model"]
    s2 = torch.load(tmp_path / "two" / "model.pt", weights_only=False)["model"]
    assert all(torch.allclose(s1[k], s2[k], atol=1e-5) for k in s1)


def test_pose_term_is_finite_and_reaches_the_features(tiny_synthetic):
    from i2pbench_matchers.matr.losses import LossConfig, sample_fine_pairs
    from i2pbench_matchers.matr.pose_loss import pose_loss
    from i2pbench_matchers.matr.train_teacher import TeacherTask

    task = TeacherTask(tiny_synthetic[0] / "out", "cpu", {"max_points_train": 1500, "pose_weight": 1.0})
    task.load_state(task.prepare_state())
    torch.manual_seed(0)
    model = task.build_model()
    batch = task.sample(0, 0)
    terms = task.loss(model(*task.forward_inputs(batch, "cpu")), batch, torch.Generator().manual_seed(0))
    assert set(terms) >= {"loss", "coarse", "fine", "pose"} and torch.isfinite(terms["pose"])
    # features that match every ground-truth pair: the soft assignment finds them, the weighted PnP
    # lands near the truth (under the clip) and the gradient reaches both modalities' features
    gt = dict(batch["gt"], points0=batch["points"][0])
    h, w = batch["image"].shape
    codes = torch.nn.functional.normalize(torch.randn(len(gt["pcd_corr"]), 16, generator=torch.Generator().manual_seed(1)), dim=1)
    img = torch.zeros(h * w, 16)
    img[gt["img_corr_rc"][:, 0] * w + gt["img_corr_rc"][:, 1]] = codes
    pcd = torch.zeros(len(batch["points"][0]), 16)
    pcd[gt["pcd_corr"]] = codes
    img.requires_grad_(True)
    pcd.requires_grad_(True)
    sel = sample_fine_pairs(len(gt["pcd_corr"]), LossConfig(), torch.Generator().manual_seed(0))
    value = pose_loss({"img_feats_f": img, "pcd_feats_f": pcd}, gt, batch, sel)
    assert value.item() < 0.05                      # rotation (rad) + translation (m) error
    value.backward()
    assert img.grad.abs().sum() > 0 and pcd.grad.abs().sum() > 0


def test_shipped_checkpoint_is_half_size_and_loads_strictly(matr_fixture, tmp_path):
    from i2pbench.zoo_ship import ship_checkpoint

    sd, _, _ = matr_fixture
    src = tmp_path / "full.pt"
    torch.save({"model": sd, "config": PRESETS["fixture"].to_dict(), "neighbor_limits": [43, 49, 45, 43]}, src)
    ship_checkpoint(src, tmp_path / "small.pt")
    assert (tmp_path / "small.pt").stat().st_size < 0.6 * src.stat().st_size
    model, ckpt = load_checkpoint(tmp_path / "small.pt")
    assert ckpt["neighbor_limits"] == [43, 49, 45, 43]
    p = dict(model.named_parameters())["img_backbone.encoder1.conv.weight"]
    assert p.dtype == torch.float32 and torch.allclose(p, sd["img_backbone.encoder1.conv.weight"], atol=1e-3)


def test_training_log_gains_columns_for_terms_that_appear_later(tmp_path):
    from i2pbench.training import Trainer, read_log

    path = tmp_path / "log.csv"
    fields = Trainer._append_log(path, {"step": 1, "loss": 2.0}, None)
    Trainer._append_log(path, {"step": 2, "loss": 1.5, "teach": 0.3}, fields)
    rows = read_log(path)
    assert [r["step"] for r in rows] == [1, 2] and rows[1]["teach"] == 0.3 and np.isnan(rows[0]["teach"])


def _fixture_model_and_input(matr_fixture, tmp_path):
    """The reference fixture's model (loaded as an official checkpoint), its prepared input and the
    matching options the fixture tests use (k 5 / 0.85, fine k 2 / 0.5)."""
    sd, inp, out = matr_fixture
    path = tmp_path / "official.pth"
    torch.save({"model": sd}, path)
    model, _ = load_checkpoint(path, "fixture")
    return model, _fixture_input(inp, out), dict(coarse_k=5, coarse_threshold=0.85, fine_k=2, fine_threshold=0.5)


def test_bf16_image_backbone_is_an_opt_in_approximation(matr_fixture, tmp_path):
    model, x, opt = _fixture_model_and_input(matr_fixture, tmp_path)
    fp = match_input(model, x, **opt)
    bf = match_input(model, x, **opt, image_precision="bf16")
    pairs = lambda r: {tuple(p) for p in r["patch_pairs"]}
    corr = lambda r: {(tuple(p), i) for p, i in zip(r["pixels_xy"], r["point_indices"])}
    shared_c = len(pairs(fp) & pairs(bf)) / len(pairs(fp))
    shared_f = len(corr(fp) & corr(bf)) / len(corr(fp))
    print(f"bf16 keeps {shared_c:.1%} of the coarse pairs and {shared_f:.1%} of the fine correspondences")
    assert shared_c > 0.9 and shared_f > 0.7           # close to the reference, but not it
    assert not (shared_c == 1 and shared_f == 1 and np.array_equal(fp["scores"], bf["scores"]))
    with pytest.raises(ValueError, match="fp32 or bf16"):
        match_input(model, x, image_precision="fp16")


def test_fine_stride_one_matches_on_every_pixel_and_keeps_the_coarse_pairs(matr_fixture, tmp_path):
    from i2pbench_matchers.matr.teacher import TeacherParams

    model, x, opt = _fixture_model_and_input(matr_fixture, tmp_path)
    ref = match_input(model, x, **opt)
    explicit = match_input(model, x, **opt, fine_stride=2)
    every = match_input(model, x, **opt, fine_stride=1)
    for k in ("pixels_xy", "point_indices", "scores", "patch_pairs"):
        assert np.array_equal(ref[k], explicit[k])           # 2 is the reference, the default
    assert np.array_equal(ref["patch_pairs"], every["patch_pairs"])   # the coarse level is untouched
    assert (ref["pixels_xy"] % 2 == 0).all()                 # fixture at 480x640: model pixels = image pixels
    odd = (every["pixels_xy"] % 2 != 0).any(1)
    assert odd.any() and (~odd).any()                        # the odd rows / columns now compete too
    with pytest.raises(ValueError, match="fine_stride must be 1 or 2"):
        TeacherParams(fine_stride=3)


def test_time_budget_stops_cleanly_and_resume_finishes(tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    part = _train(data, tmp_path / "r", "--max-steps", "3", "--time-budget", "0.0001")   # 6 ms: one step
    assert part.returncode == 0, part.stdout + part.stderr
    ck = torch.load(tmp_path / "r" / "checkpoint.pt", weights_only=False)
    exported = torch.load(tmp_path / "r" / "model.pt", weights_only=False)
    assert ck["step"] == 1 and exported["trained_steps"] == 1
    assert len((tmp_path / "r" / "train_log.csv").read_text().splitlines()) == 2
    rest = _train(data, tmp_path / "r", "--max-steps", "3", "--resume", "--snapshot-every", "2")
    assert rest.returncode == 0, rest.stdout + rest.stderr
    assert torch.load(tmp_path / "r" / "checkpoint.pt", weights_only=False)["step"] == 3
    snaps = sorted(p.name for p in (tmp_path / "r" / "snapshots").iterdir())
    assert snaps == ["model-step000002.pt"]
    assert torch.load(tmp_path / "r" / "snapshots" / snaps[0], weights_only=False)["trained_steps"] == 2
    assert len((tmp_path / "r" / "train_log.csv").read_text().splitlines()) == 4
    # resuming the finished run again (other chunk settings) rewrites neither file: evaluations
    # record model.pt's sha256
    files = {n: (tmp_path / "r" / n).read_bytes() for n in ("checkpoint.pt", "model.pt")}
    again = _train(data, tmp_path / "r", "--max-steps", "3", "--resume", "--snapshot-every", "5")
    assert again.returncode == 0, again.stdout + again.stderr
    assert all((tmp_path / "r" / n).read_bytes() == b for n, b in files.items())
    bad = _train(data, tmp_path / "neg", "--max-steps", "-1")
    assert bad.returncode == 2 and "--max-steps" in bad.stdout and not (tmp_path / "neg").exists()


def test_sigterm_saves_the_step_reached_and_resume_continues(tiny_synthetic, tmp_path):
    """A stop signal (a session's end, ``kill``) checkpoints at the end of the step in progress,
    even between the 50-step checkpoints, and exits 128 + 15 so wrapper scripts do not go on."""
    import signal
    import time

    data, out = tiny_synthetic[0] / "out", tmp_path / "r"
    cmd = [sys.executable, "-m", "i2pbench.cli", "train", "teacher", "--data", str(data), "--out", str(out), *SMALL_RUN,
           "--checkpoint-every", "1000", "--max-steps", "500"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log = out / "train_log.csv"
    deadline = time.monotonic() + 300
    while not (log.is_file() and len(log.read_text().splitlines()) >= 3) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[0]
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    text = proc.communicate(timeout=300)[0]
    assert proc.returncode == 128 + signal.SIGTERM, text
    assert "SIGTERM" in text and "--resume" in text
    step = torch.load(out / "checkpoint.pt", weights_only=False)["step"]
    assert 2 <= step < 500
    assert torch.load(out / "model.pt", weights_only=False)["trained_steps"] == step
    assert len(log.read_text().splitlines()) == step + 1
    rest = _train(data, out, "--max-steps", str(step + 1), "--resume")
    assert rest.returncode == 0, rest.stdout + rest.stderr
    assert len(log.read_text().splitlines()) == step + 2


def test_bf16_training_keeps_float32_weights_and_its_precision_on_resume(tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    one = _train(data, tmp_path / "bf", "--max-steps", "1", "--precision", "bf16", "--param", "photometric=1")
    assert one.returncode == 0, one.stdout + one.stderr
    two = _train(data, tmp_path / "bf", "--max-steps", "2", "--resume", "--param", "photometric=1")
    assert two.returncode == 0, two.stdout + two.stderr
    ck = torch.load(tmp_path / "bf" / "checkpoint.pt", weights_only=False)
    assert ck["settings"]["precision"] == "bf16" and ck["step"] == 2
    assert ck["config"]["sample"] == {"photometric": 1.0}
    assert all(v.dtype == torch.float32 for v in ck["model"].values() if v.is_floating_point())
    from i2pbench.training import read_log

    rows = read_log(tmp_path / "bf" / "train_log.csv")
    assert len(rows) == 2 and all(np.isfinite(r["loss"]) and r["update_skipped"] == 0 for r in rows)
    # the exported weights load into the plain (contiguous, float32) model
    model, _ = load_checkpoint(tmp_path / "bf" / "model.pt", "cpu")
    assert not model.channels_last
    typo = _train(data, tmp_path / "bad", "--max-steps", "1", "--precision", "fp16")
    assert typo.returncode == 2 and "precision" in typo.stdout


def test_photometric_jitter_changes_colours_only_and_is_seeded():
    from i2pbench_matchers.matr.inputs import photometric_jitter

    rgb = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    assert photometric_jitter(rgb, np.random.default_rng(1), 0.0) is rgb              # off: no draw, no change
    a = photometric_jitter(rgb, np.random.default_rng(1), 1.0)
    b = photometric_jitter(rgb, np.random.default_rng(1), 1.0)
    c = photometric_jitter(rgb, np.random.default_rng(2), 1.0)
    assert a.dtype == np.uint8 and a.shape == rgb.shape and np.array_equal(a, b) and not np.array_equal(a, c)
    diff = np.abs(a.astype(int) - rgb.astype(int))
    assert diff.mean() > 1 and diff.mean() < 60     # visible, not destroyed
    # the structure survives: the jittered gray image still correlates with the original
    ga, g0 = gray_image(a).ravel(), gray_image(rgb).ravel()
    assert np.corrcoef(ga, g0)[0, 1] > 0.8


def test_knn_interpolate_runs_under_bf16_autocast():
    from i2pbench_matchers.matr.point_backbone import knn_interpolate

    g = torch.Generator().manual_seed(0)
    q, s = torch.rand(50, 3, generator=g), torch.rand(80, 3, generator=g)
    feats = torch.rand(80, 16, generator=g)
    idx = torch.randint(0, 81, (50, 6), generator=g)      # 80 = padding
    ref = knn_interpolate(q, s, feats, idx)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = knn_interpolate(q, s, feats.bfloat16(), idx)
    assert low.dtype == torch.bfloat16
    assert torch.allclose(low.float(), ref, atol=2e-2)


class _Payload:
    """Unpickling this object would create a file: the marker that code ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_checkpoints_are_never_unpickled(tiny_synthetic, tmp_path):
    """A checkpoint whose pickle names arbitrary callables is refused by every loader, before any
    of its code runs (eval --checkpoint, train --init, train --resume, ship)."""
    from i2pbench.files import UntrustedFileError, load_torch_file
    from i2pbench.zoo_ship import ship_checkpoint

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"model": {}, "x": _Payload(marker)}, evil)
    with pytest.raises(ValueError, match="never unpickles"):
        load_checkpoint(evil, "cpu")
    with pytest.raises(UntrustedFileError):
        load_torch_file(evil, what="training checkpoint")
    with pytest.raises(UntrustedFileError):
        ship_checkpoint(evil, tmp_path / "out.pt")
    assert not marker.exists()
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.pt").write_bytes(evil.read_bytes())
    res = cli("train", "teacher", "--data", tiny_synthetic[0] / "out", "--out", run, "--resume", "--workers", "0")
    assert res.returncode == 2 and "never unpickles" in res.stdout and "Traceback" not in res.stdout + res.stderr
    data = str(tiny_synthetic[0] / "out")
    for cmd in (["eval", "--matcher", "teacher", "--checkpoint", str(evil), "--data", data, "--out", str(tmp_path / "ev")],
                ["train", "teacher", "--data", data, "--out", str(tmp_path / "init"), "--init", str(evil),
                 "--workers", "0", "--max-steps", "1"]):
        res = cli(*cmd)
        assert res.returncode == 2 and "never unpickles" in res.stdout, (cmd[0], res.stdout + res.stderr)
        assert "Traceback" not in res.stdout + res.stderr
    assert not marker.exists()
    # the shipped teacher-family checkpoints load with the weights-only loader as they are (the
    # baselines' files load into their own models: tests/test_zoo.py)
    from i2pbench.zoo import load_zoo

    shipped = [e.path for e in load_zoo().values() if e.matcher in ("teacher", "teamatch")]
    assert len(shipped) >= 8
    for path in shipped:
        model, ck = load_checkpoint(path, "cpu")
        assert ck["format"] and sum(p.numel() for p in model.parameters()) > 1e6
    truncated = tmp_path / "trunc.pt"
    good = tmp_path / "good.pt"
    torch.save({"model": {"w": torch.zeros(3)}}, good)
    truncated.write_bytes(good.read_bytes()[:40])
    (run / "checkpoint.pt").write_bytes(truncated.read_bytes())   # --resume on a truncated checkpoint
    res = cli("train", "teacher", "--data", data, "--out", run, "--resume", "--workers", "0")
    assert res.returncode == 2 and "not a readable training checkpoint" in res.stdout, res.stdout + res.stderr
    with pytest.raises(ValueError, match="not a readable"):
        load_checkpoint(truncated, "cpu")
    with pytest.raises(ValueError, match="is a directory"):
        load_checkpoint(tmp_path, "cpu")


def test_warmup_ramps_the_learning_rate_and_is_kept_on_resume(tiny_synthetic, tmp_path):
    from i2pbench.training import read_log, warmup_factor

    assert [warmup_factor(s, 4) for s in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert warmup_factor(0, 0) == 1.0
    data = tiny_synthetic[0] / "out"
    one = _train(data, tmp_path / "w", "--max-steps", "2", "--warmup-steps", "4")
    assert one.returncode == 0, one.stdout + one.stderr
    two = _train(data, tmp_path / "w", "--max-steps", "3", "--resume")      # the run keeps its warm-up
    assert two.returncode == 0, two.stdout + two.stderr
    rows = read_log(tmp_path / "w" / "train_log.csv")
    s = torch.load(tmp_path / "w" / "checkpoint.pt", weights_only=False)["settings"]
    assert s["warmup_steps"] == 4
    # the per-epoch decay still applies on top of the ramp
    want = [s["lr"] * s["lr_decay"] ** r["epoch"] * f for r, f in zip(rows, (0.25, 0.5, 0.75))]
    assert np.allclose([r["lr"] for r in rows], want)
    bad = _train(data, tmp_path / "neg", "--max-steps", "1", "--warmup-steps", "-3")
    assert bad.returncode == 2 and "--warmup-steps" in bad.stdout


def test_gradient_norm_is_logged_and_the_opt_in_clip_scales_the_update(tiny_synthetic, tmp_path):
    from i2pbench.training import read_log

    data = tiny_synthetic[0] / "out"
    runs, logs = {}, {}
    for name, extra in (("plain", ()), ("clip", ("--grad-clip", "1e-3")), ("loose", ("--grad-clip", "1e12"))):
        r = _train(data, tmp_path / name, "--max-steps", "2", *extra)
        assert r.returncode == 0, r.stdout + r.stderr
        runs[name] = torch.load(tmp_path / name / "model.pt", weights_only=True)["model"]
        logs[name] = read_log(tmp_path / name / "train_log.csv")
    norms = [row["grad_norm"] for row in logs["plain"]]
    assert all(np.isfinite(n) and n > 1e-3 for n in norms)
    # the logged norm is the one before clipping: the first gradient is the same in every run
    assert logs["clip"][0]["grad_norm"] == pytest.approx(norms[0], rel=1e-6)
    same = lambda a, b: all(torch.equal(a[k], b[k]) for k in a)  # noqa: E731
    # a clip above every norm scales nothing (the run is the plain one, bit for bit); a clip below
    # them rescales both gradients to one norm, which Adam's second update sees (its first is
    # scale-free), so the weights part
    assert same(runs["loose"], runs["plain"])
    assert not same(runs["clip"], runs["plain"])
    s = torch.load(tmp_path / "clip" / "checkpoint.pt", weights_only=False)["settings"]
    assert s["grad_clip"] == 1e-3
    bad = _train(data, tmp_path / "neg", "--max-steps", "1", "--grad-clip", "-1")
    assert bad.returncode == 2 and "gradient clip" in bad.stdout


def test_bf16_on_a_cpu_without_bfloat16_units_warns_and_fp32_does_not():
    """An AVX2-only CPU emulates bfloat16 (16-21 s per step against 2.2-2.5 s in fp32, measured): a bf16
    run there says so; a CPU with AVX512-BF16 or AMX, fp32, a GPU, or an unknown CPU say nothing."""
    from i2pbench.training import bf16_speed_warning, cpu_has_native_bf16

    avx2 = "processor\t: 0\nflags\t\t: fpu sse sse2 avx avx2 fma\nprocessor\t: 1\nflags\t\t: fpu sse sse2 avx avx2 fma\n"
    amx = "flags\t\t: fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n"
    avx512_only = "flags\t\t: fpu avx2 avx512f avx512bw\n"
    assert cpu_has_native_bf16(avx2) is False
    assert cpu_has_native_bf16(amx) is True
    assert cpu_has_native_bf16(avx512_only) is False
    assert cpu_has_native_bf16("model name : something\n") is None   # no flags line: unknown
    msg = bf16_speed_warning("bf16", "cpu", avx2)
    assert msg and "--precision fp32" in msg and "avx512_bf16" in msg
    assert bf16_speed_warning("bf16", "cpu", amx) is None
    assert bf16_speed_warning("fp32", "cpu", avx2) is None
    assert bf16_speed_warning("bf16", "cuda", avx2) is None
    assert bf16_speed_warning("bf16", "cpu", "") is None


def test_a_checkpoint_saved_before_a_new_setting_resumes_only_at_its_legacy_value():
    """A TeaMatch run saved before pose_min_inlier_ratio existed resumes with the value that
    reproduces it (0), and the error for any other value says how to resume; real differences
    are named."""
    from i2pbench_matchers.teamatch.task import TeaMatchTask

    from i2pbench.training import config_mismatch

    legacy = TeaMatchTask.legacy_config_values          # declared by the task, not the generic trainer
    saved = {"preset": "cpu", "teamatch": {"lambda_t": 0.1}}
    now = {"preset": "cpu", "teamatch": {"lambda_t": 0.1, "pose_min_inlier_ratio": 0.0}}
    assert config_mismatch(saved, now, legacy) is None
    assert config_mismatch(saved, now) is not None      # a task without the declaration: a real difference
    why = config_mismatch(saved, {"preset": "cpu", "teamatch": {"lambda_t": 0.1, "pose_min_inlier_ratio": 0.1}}, legacy)
    assert "--param pose_min_inlier_ratio=0.0" in why and "teamatch" in why
    why = config_mismatch(saved, {"preset": "paper", "teamatch": {"lambda_t": 0.1, "pose_min_inlier_ratio": 0.0}},
                          legacy)
    assert why == "settings that differ: preset"
    assert config_mismatch(saved, dict(saved)) is None
    assert config_mismatch(None, saved) == "the checkpoint holds no configuration"
