"""Inputs checked against their manifest, outputs that cannot lie or clobber, and the patch cache:
each case was wrong with exit code 0, or a traceback, before these checks existed."""

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from conftest import REPO
from typer.testing import CliRunner

from i2pbench.cli import app
from i2pbench.compare import CompareError, compare
from i2pbench.evaluate import evaluate
from i2pbench.files import read_intrinsics_file
from i2pbench.manifest import ManifestError, read_pairs
from i2pbench.predict import predict


@pytest.fixture
def data(tiny_synthetic, tmp_path):
    """A private copy of the tiny prepared folder (tests edit its files)."""
    dst = tmp_path / "data"
    shutil.copytree(tiny_synthetic[2].out, dst, ignore=shutil.ignore_patterns("cache"))
    return dst


def _test_rows(folder):
    return [r for r in read_pairs(folder) if r["split"] == "test"]


def _summary(ev):
    return json.loads((ev / "summary.json").read_text())


def _results(ev):
    import pandas as pd

    return pd.read_csv(ev / "results.csv", keep_default_na=False).set_index("pair_id")


def test_a_depth_image_of_another_size_is_a_counted_failure_naming_the_file(data, tmp_path):
    run = predict(data, "oracle", tmp_path / "run", show_progress=False)
    row = _test_rows(data)[0]
    depth = data / row["depth_file"]
    cv2.imwrite(str(depth), np.full((240, 320), 1000, np.uint16))          # half size, still a valid PNG
    hit = [r["pair_id"] for r in _test_rows(data) if r["depth_file"] == row["depth_file"]]
    ev = evaluate(run, show_progress=False)
    res = _results(ev)
    for pid in hit:
        assert res.loc[pid, "status"] == "bad_input" and res.loc[pid, "ir"] == 0 and res.loc[pid, "rr"] == 0
        assert str(depth) in res.loc[pid, "error"] and "320x240" in res.loc[pid, "error"]
    assert _summary(ev)["status"]["bad_input"] == len(hit)
    assert (res.loc[[p for p in res.index if p not in hit], "status"] == "ok").all()
    # predicting on the edited folder records the same reason per pair, and goes on
    run2 = predict(data, "oracle", tmp_path / "run2", show_progress=False)
    err = json.loads((run2 / "predictions" / f"{hit[0]}.error.json").read_text())
    assert "PairInputError" in err["error"] and str(depth) in err["error"]


def test_a_cloud_that_differs_from_num_points_is_a_counted_failure(data, tmp_path):
    run = predict(data, "oracle", tmp_path / "run", show_progress=False)
    row = _test_rows(data)[0]
    cloud = data / row["cloud_file"]
    np.save(cloud, np.load(cloud)[:100])
    res = _results(evaluate(run, show_progress=False))
    pid = row["pair_id"]
    assert res.loc[pid, "status"] == "bad_input" and f"num_points {row['num_points']}" in res.loc[pid, "error"]


def _edit_line(folder, n, edit):
    path = folder / "pairs.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    lines[n - 1] = edit(lines[n - 1])
    path.write_bytes(b"".join(lines))


def test_an_unknown_split_is_refused_with_its_line(data):
    _edit_line(data, 2, lambda b: b.replace(b'"split": "', b'"split": "x'))
    with pytest.raises(ManifestError, match=r"pairs\.jsonl:2: split 'x\w+' is not one of train, val, test"):
        read_pairs(data)


def test_a_non_utf8_byte_names_file_and_line(data):
    _edit_line(data, 3, lambda b: b.replace(b'"scene": "', b'"scene": "\xff'))
    with pytest.raises(ManifestError, match=r"pairs\.jsonl:3: not UTF-8 text \(byte 0xff"):
        read_pairs(data)


def test_manifest_intrinsics_need_positive_focal_lengths(data):
    _edit_line(data, 1, _zero_fx)
    with pytest.raises(ManifestError, match=r"pairs\.jsonl:1: intrinsics need positive focal lengths, got fx = 0"):
        read_pairs(data)


def _zero_fx(line: bytes) -> bytes:
    row = json.loads(line)
    row["intrinsics"][0][0] = 0.0
    return (json.dumps(row) + "\n").encode()


def test_intrinsics_files_with_text_or_zero_focal_length_name_the_file(tmp_path):
    text = tmp_path / "camera-intrinsics.txt"
    text.write_text("585 0 320\n0 585 240\nzero 0 1\n")
    with pytest.raises(ValueError, match=rf"{text}: not a 3x3 intrinsics matrix as text"):
        read_intrinsics_file(text)
    text.write_text("0 0 320\n0 585 240\n0 0 1\n")
    with pytest.raises(ValueError, match=rf"{text}: focal lengths must be positive, got fx = 0"):
        read_intrinsics_file(text)
    text.write_text("585 0 320\n0 585 240\n0 0 2\n")
    with pytest.raises(ValueError, match="last row"):
        read_intrinsics_file(text)


def _two_oracle_runs(data, tmp_path):
    a = evaluate(predict(data, "oracle", tmp_path / "a", show_progress=False), show_progress=False)
    b = evaluate(predict(data, "oracle", tmp_path / "b", params={"outlier_ratio": 0.5}, show_progress=False),
                 show_progress=False)
    return a, b


def test_compare_refuses_nan_in_ir_or_rr_and_says_which_metric_it_leaves_out(data, tmp_path):
    a, b = _two_oracle_runs(data, tmp_path)
    res = compare([tmp_path / "a"], [tmp_path / "b"], boot=100)
    assert set(res["metrics"]) == {"ir", "fmr", "rr"} and "pir" in res["not_compared"]   # no patch pairs: said
    csv = b / "results.csv"
    lines = csv.read_text().splitlines()
    cols = lines[0].split(",")
    cells = lines[1].split(",")
    cells[cols.index("rr")] = "nan"
    csv.write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
    with pytest.raises(CompareError, match=rf"{csv}: rr is missing \(NaN\) for pair {cells[0]}"):
        compare([tmp_path / "a"], [tmp_path / "b"], boot=100)
    out = CliRunner().invoke(app, ["compare", "--a", str(tmp_path / "a"), "--b", str(tmp_path / "b"), "--boot", "100"])
    assert out.exit_code == 2 and "rr is missing" in out.output and "Traceback" not in out.output


def test_compare_and_report_refuse_to_clobber_and_fail_in_one_line(data, tmp_path):
    _two_oracle_runs(data, tmp_path)
    runner = CliRunner()
    base = ["compare", "--a", str(tmp_path / "a"), "--b", str(tmp_path / "b"), "--boot", "100"]
    target = tmp_path / "cmp.json"
    target.write_text("{}")
    out = runner.invoke(app, base + ["--out", str(target)])
    assert out.exit_code == 2 and "--overwrite" in out.output and target.read_text() == "{}"
    out = runner.invoke(app, base + ["--out", str(target), "--overwrite"])
    assert out.exit_code == 0 and "metrics" in json.loads(target.read_text())
    for bad in (tmp_path, "/proc/i2pbench-no/cmp.json"):                 # a folder; an unwritable place
        out = runner.invoke(app, base + ["--out", str(bad)])
        assert out.exit_code == 2 and "error:" in out.output and "Traceback" not in out.output, out.output
    rep = ["report", "--results", f"{tmp_path / 'a'}:A", "--no-figures"]
    first = runner.invoke(app, rep + ["--out", str(tmp_path / "rep")])
    assert first.exit_code == 0, first.output
    again = runner.invoke(app, rep + ["--out", str(tmp_path / "rep")])
    assert again.exit_code == 2 and "--overwrite" in again.output
    assert runner.invoke(app, rep + ["--out", str(tmp_path / "rep"), "--overwrite"]).exit_code == 0
    for bad in (target, "/proc/i2pbench-no/rep"):
        out = runner.invoke(app, rep + ["--out", str(bad)])
        assert out.exit_code == 2 and "error:" in out.output and "Traceback" not in out.output, out.output


def test_ship_on_a_refused_checkpoint_is_one_line(tmp_path):
    import json
    import os
    import shutil
    from argparse import Namespace

    run = tmp_path / "run"
    run.mkdir()
    # a Python object inside: the weights-only loader refuses it, and nothing is shipped
    torch.save({"model": {}, "trained_steps": 1, "x": Namespace(a=1)}, run / "model.pt")
    (run / "run.json").write_text(json.dumps({"config": {"preset": "cpu", "protocol": "synthetic"},
                                              "settings": {"max_steps": 1, "seed": 1}, "task": "teacher"}))
    (run / "train_log.csv").write_text("step,time_s\n1,1.0\n")
    (tmp_path / "checkpoints").mkdir()
    manifest = tmp_path / "checkpoints" / "zoo.toml"
    shutil.copyfile(REPO / "checkpoints" / "zoo.toml", manifest)
    before = manifest.read_text()
    out = subprocess.run([sys.executable, "-m", "i2pbench.cli", "zoo", "ship", str(run), "--name", "teacher-bad",
                          "--experiment", "x.toml#a-s1"], capture_output=True, text=True, cwd=REPO, timeout=120,
                         env=os.environ | {"I2PBENCH_ZOO": str(manifest), "COLUMNS": "400"})
    assert out.returncode == 2 and out.stdout.startswith("error:") and "Traceback" not in out.stdout + out.stderr
    assert "refused" in out.stdout and len(out.stdout.strip().splitlines()) == 1, out.stdout
    assert manifest.read_text() == before and not (tmp_path / "checkpoints" / "teacher-bad.pt").exists()


def test_a_refused_init_leaves_no_run_folder(tiny_synthetic, tmp_path):
    bad = tmp_path / "missing.pt"
    out = subprocess.run([sys.executable, "-m", "i2pbench.cli", "train", "teacher", "--data",
                          str(tiny_synthetic[2].out), "--out", str(tmp_path / "run"), "--init", str(bad),
                          "--max-steps", "1", "--workers", "0", "--threads", "1"],
                         capture_output=True, text=True, cwd=REPO, timeout=300)
    assert out.returncode == 2 and "missing.pt" in out.stdout
    assert not (tmp_path / "run").exists()


def test_patch_cache_gives_the_computed_pir_and_is_keyed_by_content(tiny_synthetic, tmp_path):
    from i2pbench.evaluate import patch_pairs_ground_truth
    from i2pbench.loader import PreparedPairs

    pairs = PreparedPairs(tiny_synthetic[2].out, "test")
    pair, target = pairs.load(0, color=False)
    assert pair.image is None                              # evaluation never decodes the colour image
    from i2pbench.patches import point_nodes

    nodes = point_nodes(pair.points)[-1]
    direct = patch_pairs_ground_truth(pair, target, nodes, pairs.protocol)
    cache = tmp_path / "cache"
    first = patch_pairs_ground_truth(pair, target, nodes, pairs.protocol, cache)
    files = list(cache.iterdir())
    assert len(files) == 1 and np.array_equal(first, direct) and len(direct) > 0
    again = patch_pairs_ground_truth(pair, target, nodes, pairs.protocol, cache)
    assert np.array_equal(again, direct) and list(cache.iterdir()) == files
    # other nodes are another key, never the stale answer
    other = patch_pairs_ground_truth(pair, target, nodes[::2], pairs.protocol, cache)
    assert len(list(cache.iterdir())) == 2 and not np.array_equal(other, direct)
    # a damaged cache file is recomputed, not trusted
    files[0].write_bytes(b"not an npz")
    assert np.array_equal(patch_pairs_ground_truth(pair, target, nodes, pairs.protocol, cache), direct)


def test_evaluate_fills_the_benchmark_patch_cache_once_and_every_run_reads_it(tiny_synthetic, tmp_path):
    import shutil

    from i2pbench.evaluate import patch_cache_dir

    data = tmp_path / "data"
    shutil.copytree(tiny_synthetic[2].out, data, ignore=shutil.ignore_patterns("cache"))   # a cache of its own
    run = predict(data, "oracle", tmp_path / "run", params={"patches": True, "outlier_ratio": 0.3},
                  show_progress=False)
    a = _results(evaluate(run, show_progress=False))
    shared = data / "cache" / "patch-gt"
    cached = sorted(shared.iterdir())
    assert len(cached) == len(a) and not (run / "cache").exists()
    b = _results(evaluate(run, ransac_seeds=2, show_progress=False))
    assert sorted(shared.iterdir()) == cached
    assert (a["pir"] == b["pir"]).all() and (a["ir"] == b["ir"]).all() and a["pir"].between(0, 1).all()
    # another run on the benchmark with the same point nodes computes nothing again
    other = predict(data, "oracle", tmp_path / "other", params={"patches": True, "outlier_ratio": 0.6},
                    show_progress=False)
    c = _results(evaluate(other, show_progress=False))
    assert sorted(shared.iterdir()) == cached and c["pir"].between(0, 1).all()
    # a data folder that cannot hold the cache: the run's own folder does
    blocked = tmp_path / "blocked"
    blocked.mkdir()
    (blocked / "cache").write_text("a file where the cache folder would go")
    assert patch_cache_dir(blocked, run) == run / "cache" / "patch-gt"


def test_report_quotes_the_evaluation_it_is_asked_for_after_eval_evaluate_eval(tiny_synthetic, tmp_path):
    """The trap: `eval`, then `evaluate --ransac-seeds 5`, then `eval` again once made `report` quote
    the 1-order evaluation (the newest). Now the unchanged re-evaluation leaves its files alone, and
    a run with several evaluations is quoted only by name."""
    from i2pbench.report import ReportError, find_entries

    runner = CliRunner()
    data = str(tiny_synthetic[2].out)
    ev = ["eval", "--matcher", "oracle", "--param", "outlier_ratio=0.6", "--data", data, "--out", str(tmp_path / "e")]
    assert runner.invoke(app, ev).exit_code == 0
    run = tmp_path / "e" / "occlusion-0.00"
    (one,) = list(run.glob("eval-*"))
    stamp = (one / "results.csv").stat().st_mtime_ns
    assert runner.invoke(app, ["evaluate", "--run", str(run), "--ransac-seeds", "5"]).exit_code == 0
    (five,) = [p for p in run.glob("eval-*") if p != one]
    assert runner.invoke(app, ev).exit_code == 0
    assert (one / "results.csv").stat().st_mtime_ns == stamp          # unchanged inputs: files left alone
    rep = ["report", "--results", f"{tmp_path / 'e'}:oracle", "--no-figures", "--out", str(tmp_path / "rep")]
    refused = runner.invoke(app, rep)
    assert refused.exit_code == 2 and "2 evaluations" in refused.output and "--evaluation" in refused.output
    assert runner.invoke(app, rep + ["--evaluation", "ransac_seeds=5"]).exit_code == 0
    assert find_entries(run, evaluation={"ransac_seeds": "5"})[0].eval_dir == five
    assert find_entries(run, evaluation={"ransac_seeds": "1"})[0].eval_dir == one
    with pytest.raises(ReportError, match="no evaluation with solver=pycolmap"):
        find_entries(run, evaluation={"solver": "pycolmap"})
    cmp = runner.invoke(app, ["compare", "--a", str(run), "--b", str(run), "--boot", "100", "--evaluation",
                              "ransac_seeds=5"])
    assert cmp.exit_code == 0, cmp.output
    # a changed input (one prediction re-made) is evaluated again
    pred = next((run / "predictions").glob("*.npz"))
    pred.write_bytes(pred.read_bytes())
    assert runner.invoke(app, ["evaluate", "--run", str(run)]).exit_code == 0
    assert (one / "results.csv").stat().st_mtime_ns != stamp


def test_peak_memory_of_a_match_sees_torch_tensors_and_reaches_table_9(tiny_synthetic, tmp_path):
    """A matcher that holds a 256 MiB torch tensor while matching: the resident-set peak sees it,
    the traced heap (tracemalloc) does not; results.csv, the summary and Table 9 carry the former."""
    import pandas as pd

    from i2pbench.matcher import Matcher
    from i2pbench.predict import peak_rss_mb, reset_peak_rss
    from i2pbench.report import write_report
    from i2pbench.types import Correspondences

    if not reset_peak_rss() or not np.isfinite(peak_rss_mb()):
        pytest.skip("no resettable resident-set peak here (/proc/self/clear_refs)")

    class Hungry(Matcher):
        name = "hungry"
        mib = 256

        def match(self, pair):
            if self.mib:
                big = torch.ones(self.mib * 2**18)          # float32: mib MiB, touched
                assert float(big[-1]) == 1.0
                del big
            return Correspondences(np.zeros((4, 2), np.float32), pair.points[:4].astype(np.float32),
                                   np.ones(4, np.float32))

    class Light(Hungry):
        name = "light"
        mib = 0

    data = tiny_synthetic[2].out
    run = predict(data, Hungry(), tmp_path / "run", show_progress=False)
    ev = evaluate(run, show_progress=False)
    df = pd.read_csv(ev / "results.csv")
    # after the hungry run: without the reset the light one would report the hungry peak
    light = pd.read_csv(evaluate(predict(data, Light(), tmp_path / "light", show_progress=False),
                                 show_progress=False) / "results.csv")
    assert (df["peak_mem_mb"] < 64).all(), df["peak_mem_mb"]                 # tracemalloc misses the tensor
    # the peak is per match (reset before each): 256 MiB above a matcher that allocates nothing
    assert df["peak_rss_mb"].min() > light["peak_rss_mb"].max() + 200, (df["peak_rss_mb"], light["peak_rss_mb"])
    s = json.loads((ev / "summary.json").read_text())
    assert s["peak_rss_mb_max"] == pytest.approx(df["peak_rss_mb"].max())
    write_report([(run, "hungry")], tmp_path / "report", figures=False)
    t9 = (tmp_path / "report" / "table9_efficiency.tex").read_text()
    row = next(line for line in t9.splitlines() if line.startswith("hungry"))
    assert f"{s['peak_rss_mb_max']:.0f}" in row and "RSS" in t9
