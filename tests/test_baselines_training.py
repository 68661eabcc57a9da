"""The baselines train with the project's trainer as the teacher does: two processes under torchrun
follow the single-process run, and bf16 training keeps float32 weights and its precision on resume."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, cli, free_port

from i2pbench.training import read_log

BASELINES = ["fcgf-2d3d", "p2-net", "predator-2d3d"]
SMALL = ["--preset", "cpu", "--param", "max_points_train=1500", "--param", "max_points_test=1500",
         "--param", "image_hw=120,160", "--workers", "0", "--threads", "1", "--val-pairs", "0", "--checkpoint-every", "1"]


def _loss_columns(rows):
    """The loss terms a trainer logs (every float column but bookkeeping)."""
    skip = {"step", "epoch", "lr", "time_s", "grad_norm", "bad_samples", "update_skipped", "skipped_terms"}
    return [k for k, v in rows[0].items() if k not in skip and isinstance(v, float) and np.isfinite(v)]


@pytest.mark.parametrize("trainer", BASELINES)
def test_two_processes_follow_the_single_process_run(trainer, tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    single = cli("train", trainer, "--data", data, "--out", tmp_path / "one", *SMALL, "--max-steps", "2", "--batch", "2")
    assert single.returncode == 0, single.stdout
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(free_port()),
           "-m", "i2pbench.cli", "train", trainer, "--data", str(data), "--out", str(tmp_path / "two"), *SMALL,
           "--max-steps", "2", "--batch", "2"]
    ddp = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert ddp.returncode == 0, ddp.stdout + ddp.stderr
    assert json.loads((tmp_path / "two" / "run.json").read_text())["world_size"] == 2
    one, two = read_log(tmp_path / "one" / "train_log.csv"), read_log(tmp_path / "two" / "train_log.csv")
    assert len(one) == len(two) == 2
    columns = _loss_columns(one)
    assert "loss" in columns
    for r1, r2 in zip(one, two):
        for k in columns:
            assert abs(r1[k] - r2[k]) <= 1e-4 * max(1.0, abs(r1[k])), (trainer, k, r1[k], r2[k])
    s1 = torch.load(tmp_path / "one" / "model.pt", weights_only=True)["model"]
    s2 = torch.load(tmp_path / "two" / "model.pt", weights_only=True)["model"]
    assert s1.keys() == s2.keys() and all(torch.allclose(s1[k], s2[k], atol=1e-5) for k in s1)


@pytest.mark.parametrize("trainer", BASELINES)
def test_bf16_training_keeps_float32_weights_and_its_precision_on_resume(trainer, tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    out = tmp_path / "bf"
    first = cli("train", trainer, "--data", data, "--out", out, *SMALL, "--max-steps", "1", "--precision", "bf16")
    assert first.returncode == 0, first.stdout
    rest = cli("train", trainer, "--data", data, "--out", out, *SMALL, "--max-steps", "2", "--resume")
    assert rest.returncode == 0, rest.stdout
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["settings"]["precision"] == "bf16" and ck["step"] == 2
    assert all(v.dtype == torch.float32 for v in ck["model"].values() if v.is_floating_point())
    rows = read_log(out / "train_log.csv")
    assert len(rows) == 2 and all(np.isfinite(r["loss"]) and r["update_skipped"] == 0 for r in rows)
