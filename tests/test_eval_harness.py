"""predict -> evaluate end to end: the oracle and random matchers pin the metrics; resume and failures."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from i2pbench.evaluate import evaluate
from i2pbench.matcher import Matcher
from i2pbench.predict import RunConfigMismatch, predict


def summary(ev_dir):
    return json.loads((ev_dir / "summary.json").read_text())


def run_eval(data, name, out, **params):
    return summary(evaluate(predict(data, name, out, params=params, show_progress=False), show_progress=False))


def test_oracle_and_random_on_synthetic(tiny_synthetic, tmp_path):
    data = tiny_synthetic[2].out
    s = run_eval(data, "oracle", tmp_path / "exact", patches=True)
    assert s["oracle"] is True and s["status"] == {"ok": s["pairs"]} and s["pairs"] > 0
    m = s["mean_over_scenes"]
    assert m["ir"] == m["fmr"] == m["rr"] == m["pmr"] == 1.0
    assert 1.0 - 1e-12 < m["pir"] <= 1.0          # n / (n + 1e-12), the reference's denominator
    s = run_eval(data, "oracle", tmp_path / "out70", outlier_ratio=0.7)
    assert abs(s["mean_over_pairs"]["ir"] - 0.30) < 0.02
    s = run_eval(data, "random", tmp_path / "random", count=300)
    assert s["mean_over_scenes"]["rr"] == 0.0 and s["oracle"] is False


@pytest.mark.shared_data
@pytest.mark.slow
def test_oracle_pir_on_real_mini(real_mini, tmp_path):
    """PIR needs the patch-level ground truth (~1 s per pair): run with -m slow."""
    s = run_eval(real_mini.out, "oracle", tmp_path / "patches", patches=True)
    m = s["mean_over_scenes"]
    assert m["ir"] == m["fmr"] == m["rr"] == m["pmr"] == 1.0 and 1.0 - 1e-12 < m["pir"] <= 1.0


@pytest.mark.shared_data
def test_oracle_on_real_mini(real_mini, tmp_path):
    """The random matcher's floor (RR 0) is pinned on the synthetic card above: on the 38 real
    pairs its all-outlier RANSAC runs every iteration (~2.5 CPU minutes) for the same check."""
    s = run_eval(real_mini.out, "oracle", tmp_path / "exact")
    assert s["pairs"] == real_mini.summary["pairs"]["test"]
    assert s["mean_over_scenes"]["ir"] == s["mean_over_scenes"]["fmr"] == s["mean_over_scenes"]["rr"] == 1.0
    s = run_eval(real_mini.out, "oracle", tmp_path / "out70", outlier_ratio=0.7, count=2000)
    assert abs(s["mean_over_pairs"]["ir"] - 0.30) < 0.02
    assert s["mean_over_scenes"]["rr"] > 0.9


def test_occlusion_removes_points_and_keeps_ground_truth(tiny_synthetic):
    from i2pbench.loader import PreparedPairs, occlude

    data = tiny_synthetic[2].out
    full, occ = PreparedPairs(data, "test"), PreparedPairs(data, "test", occlusion=0.4)
    (p0, t0), (p1, t1) = full.load(0), occ.load(0)
    assert 0.55 * len(p0.points) <= len(p1.points) <= 0.6 * len(p0.points) + 1
    assert np.array_equal(t0.cam_from_cloud, t1.cam_from_cloud)
    assert np.array_equal(p1.points, occ.load(0)[0].points)  # seeded per pair
    pts = np.random.default_rng(0).uniform(0, 2, (5000, 3))
    kept = occlude(pts, 0.2, seed=1)
    assert len(kept) <= 4000 and len(kept) > 3000


class Flaky(Matcher):
    name = "flaky"
    description = "raises on every second pair"

    def match(self, pair, target=None):
        if int(pair.pair_id[-2:]) % 2:
            raise RuntimeError("boom")
        from i2pbench.types import Correspondences

        return Correspondences.empty()


def test_matcher_errors_are_recorded_and_the_run_goes_on(tiny_synthetic, tmp_path):
    data = tiny_synthetic[2].out
    run = predict(data, Flaky(), tmp_path / "flaky", show_progress=False)
    errors = list((run / "predictions").glob("*.error.json"))
    oks = list((run / "predictions").glob("*.npz"))
    assert errors and oks
    assert "boom" in json.loads(errors[0].read_text())["error"]
    s = summary(evaluate(run, show_progress=False))
    assert s["status"].get("failed") == len(errors) and s["mean_over_pairs"]["rr"] == 0.0
    with pytest.raises(RuntimeError, match="boom"):
        predict(data, Flaky(), tmp_path / "flaky2", fail_fast=True, show_progress=False)


def test_changed_config_is_refused_without_overwrite(tiny_synthetic, tmp_path):
    data = tiny_synthetic[2].out
    predict(data, "random", tmp_path / "r", params={"count": 10}, show_progress=False)
    with pytest.raises(RunConfigMismatch):
        predict(data, "random", tmp_path / "r", params={"count": 20}, show_progress=False)
    predict(data, "random", tmp_path / "r", params={"count": 20}, overwrite=True, show_progress=False)
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert info["config"]["matcher"]["params"] == {"count": 20}
    assert info["git_revision"] and "numpy" in info["versions"]


def _cli(*args):
    return [sys.executable, "-m", "i2pbench.cli", *args]


def test_killed_eval_resumes_and_truncated_npz_is_redone(many_pairs, tmp_path):
    data = many_pairs.out
    out = tmp_path / "kill"
    proc = subprocess.Popen(_cli("eval", "--matcher", "oracle", "--data", str(data), "--out", str(out)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    pred = out / "occlusion-0.00" / "predictions"
    t0 = time.time()
    while time.time() - t0 < 120 and len(list(pred.glob("*.npz")) if pred.exists() else []) < 3:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted(pred.glob("*.npz"))
    n_total = sum(1 for r in many_pairs.pairs if r["split"] == "test")
    assert 3 <= len(done) < n_total, "the kill came too late to test resuming"
    mtimes = {p: p.stat().st_mtime_ns for p in done}
    data_bytes = done[0].read_bytes()
    done[0].write_bytes(data_bytes[: len(data_bytes) // 2])  # a truncated prediction
    res = subprocess.run(_cli("eval", "--matcher", "oracle", "--data", str(data), "--out", str(out)),
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    after = sorted(pred.glob("*.npz"))
    assert len(after) == n_total
    assert done[0].read_bytes() != data_bytes[: len(data_bytes) // 2]  # redone
    assert all(p.stat().st_mtime_ns == mtimes[p] for p in done[1:])  # finished pairs not redone
    s = summary(next((out / "occlusion-0.00").glob("eval-*")))
    assert s["mean_over_scenes"]["rr"] == 1.0


def test_two_shards_merge_to_the_single_process_result(tiny_synthetic, tmp_path):
    """`i2pbench bench shards`: one `predict` process, then two `predict --shard i/2` at once, each
    run scored by `evaluate`; the merged run equals the single one pair by pair."""
    from i2pbench.bench_shards import BenchError, bench_shards, results_rows

    data = tiny_synthetic[2].out
    f = bench_shards("oracle", data, tmp_path / "b", shards=2, params=["outlier_ratio=0.5"])
    single, merged = (tmp_path / "b" / name / "occlusion-0.00" for name in ("single", "sharded"))
    assert f["identical"] and f["single"]["pairs"] == f["sharded"]["pairs"] == len(results_rows(single)) >= 3
    assert f["sharded"]["processes"] == 2 and f["single"]["peak_rss_mb"] > 10 and f["speedup"] > 0
    assert len(list((merged / "predictions").glob("*.npz"))) == f["single"]["pairs"]
    a, b = summary(next(single.glob("eval-*"))), summary(next(merged.glob("eval-*")))
    assert a["status"] == b["status"] and a["mean_over_scenes"] == b["mean_over_scenes"]
    assert json.loads((tmp_path / "b" / "bench-shards.json").read_text())["identical"] is True
    with pytest.raises(BenchError, match="exists"):                       # timings need fresh runs
        bench_shards("oracle", data, tmp_path / "b")
    with pytest.raises(BenchError, match="exited 2"):                     # a failing command is named
        bench_shards("oracle", data, tmp_path / "c", params=["no_such_param=1"])


def test_the_cards_aggregate_picks_the_headline_mean(tiny_synthetic, tmp_path):
    """evaluation.aggregate = "mean-over-pairs" makes summary["mean"] (what tables print) the mean
    over pairs; a report refuses to put such a run beside a mean-over-scenes one."""
    import shutil

    from i2pbench.report import ReportError, write_report
    from i2pbench.results_schema import headline_mean

    data = tmp_path / "data"
    shutil.copytree(tiny_synthetic[2].out, data, ignore=shutil.ignore_patterns("cache"))
    card = data / "protocol.toml"
    card.write_text(card.read_text().replace('aggregate = "mean-over-scenes"', 'aggregate = "mean-over-pairs"'))
    s = run_eval(data, "oracle", tmp_path / "pairs", outlier_ratio=0.5)
    assert s["aggregate"] == "mean-over-pairs" and s["mean"] == s["mean_over_pairs"]
    d = run_eval(tiny_synthetic[2].out, "oracle", tmp_path / "scenes", outlier_ratio=0.5)
    assert d["aggregate"] == "mean-over-scenes" and d["mean"] == d["mean_over_scenes"]
    with pytest.raises(ReportError, match="aggregate"):
        write_report([(tmp_path / "pairs", "a"), (tmp_path / "scenes", "b")], tmp_path / "report", figures=False)
    # two scenes of 1 and 3 pairs: scenes weigh alike, pairs weigh alike
    assert headline_mean({"a": 1.0, "b": 0.0}, {"a": 1, "b": 3}, "mean-over-scenes") == 0.5
    assert headline_mean({"a": 1.0, "b": 0.0}, {"a": 1, "b": 3}, "mean-over-pairs") == 0.25


def test_a_failed_pair_gets_every_schema_column():
    from i2pbench.results_schema import COLUMNS, failed_row

    row = failed_row(3)
    assert set(row) == {c.name for c in COLUMNS} - {"pair_id", "scene", "overlap", "status"}
    assert row["ir"] == 0.0 and row["rr"] == 0.0 and row["rr_by_seed"] == "0 0 0"
