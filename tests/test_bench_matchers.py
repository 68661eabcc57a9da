"""`i2pbench bench matchers`: several models timed on the same pairs in one process."""

import json

from conftest import cli
from i2pbench_matchers.fcgf2d3d.matcher import FCGFMatcher
from i2pbench_matchers.p2net.matcher import P2NetMatcher


def test_bench_matchers_times_every_model_on_the_same_pairs(tiny_synthetic, tmp_path):
    _, _, res = tiny_synthetic
    fcgf = FCGFMatcher.example_params(tmp_path)["checkpoint"]
    p2 = P2NetMatcher.example_params(tmp_path)["checkpoint"]
    out = tmp_path / "bench.json"
    r = cli("bench", "matchers", "--data", res.out, "--model", f"fcgf-2d3d:{fcgf}", "--model", f"p2-net:{p2}",
            "--pairs", 1, "--out", out)
    assert r.returncode == 0, r.stdout
    got = json.loads(out.read_text())
    assert got["pairs"] == 1 and [row["matcher"] for row in got["rows"]] == ["fcgf-2d3d", "p2-net"]
    for row in got["rows"]:
        assert row["pairs"] == 1 and row["median_ms"] > 0 and row["q1_ms"] <= row["median_ms"] <= row["q3_ms"]
        assert abs(row["weights_m"] - 3.25) < 0.002   # the cpu preset of both: 3,250,480 parameters (+ float buffers)
    assert "p2-net" in r.stdout and "median ms" in r.stdout


def test_bench_matchers_refuses_unknown_models_and_the_oracle(tiny_synthetic, tmp_path):
    _, _, res = tiny_synthetic
    r = cli("bench", "matchers", "--data", res.out, "--model", "no-such-model")
    assert r.returncode != 0 and "--model no-such-model" in r.stdout and "Traceback" not in r.stdout
    r = cli("bench", "matchers", "--data", res.out, "--model", f"teacher:{tmp_path / 'missing.pt'}")
    assert r.returncode != 0 and "is not a file" in r.stdout and "Traceback" not in r.stdout
