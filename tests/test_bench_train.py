"""`i2pbench bench train`: the phases of a training step of several trainers, interleaved."""

import json

from conftest import cli


def test_bench_train_times_every_phase_of_every_trainer(tiny_synthetic, tmp_path):
    _, _, res = tiny_synthetic
    out = tmp_path / "bench.json"
    r = cli("bench", "train", "--data", res.out, "--trainer", "teacher", "--trainer", "fcgf-2d3d", "--steps", 2,
            "--param", "photometric=0.5", "--param", "max_points_train=1500", "--param", "image_hw=120,160",
            "--out", out)
    assert r.returncode == 0, r.stdout
    got = json.loads(out.read_text())
    assert got["steps"] == 2 and got["params"]["photometric"] == 0.5 and got["params"]["max_points_train"] == 1500
    assert [row["trainer"] for row in got["rows"]] == ["teacher", "fcgf-2d3d"]
    for row in got["rows"]:
        phases = [row[f"{p}_s"] for p in ("sample", "forward", "loss", "backward")]
        assert row["steps"] == 2 and min(phases) > 0 and row["q1_s"] <= row["step_s"] <= row["q3_s"]
        # the step's median is the median of the per-step sums; with two steps it lies between them
        assert 0.5 * sum(phases) < row["step_s"] < 2 * sum(phases)
        assert abs(row["hours_per_1k_steps"] - row["step_s"] / 3.6) < 0.01
    # the cpu presets' parameter counts (fcgf-2d3d's docstring: 3,250,480; the teacher's: 3,116,160)
    assert [row["parameters_m"] for row in got["rows"]] == [3.116, 3.25]
    assert "fcgf-2d3d" in r.stdout and "training step" in r.stdout


def test_bench_train_refuses_unknown_trainers_params_and_folders(tiny_synthetic, tmp_path):
    _, _, res = tiny_synthetic
    r = cli("bench", "train", "--data", res.out, "--trainer", "no-such-trainer")
    assert r.returncode == 2 and "--trainer no-such-trainer" in r.stdout and "Traceback" not in r.stdout
    r = cli("bench", "train", "--data", res.out, "--trainer", "teacher", "--param", "photometrc=0.5")
    assert r.returncode == 2 and "photometrc" in r.stdout and "Traceback" not in r.stdout
    r = cli("bench", "train", "--data", tmp_path / "missing", "--trainer", "teacher")
    assert r.returncode == 2 and "missing" in r.stdout and "Traceback" not in r.stdout
    r = cli("bench", "train", "--data", res.out, "--trainer", "teacher", "--steps", 0)
    assert r.returncode == 2 and "--steps must be >= 1" in r.stdout
