"""`i2pbench curve`: every snapshot of a training run evaluated like `i2pbench eval` would, one row
per step with its CPU hours, and a clear error for a folder that is not a run."""

import csv
import json

from conftest import cli
from test_teacher import SMALL_RUN


def _summary(run_dir):
    """The headline means of the one evaluation under a predictions folder (eval-<solver>-<hash>/)."""
    (summary,) = run_dir.glob("eval-*/summary.json")
    return json.loads(summary.read_text())["mean"]


def test_curve_rows_equal_eval_of_each_snapshot(tiny_synthetic, tmp_path):
    data = tiny_synthetic[0] / "out"
    run = tmp_path / "run"
    # snapshots at steps 2 and 4 would be exported; step 3 is the last one, so model.pt stands for it
    train = cli("train", "teacher", "--data", data, "--out", run, *SMALL_RUN, "--checkpoint-every", "1",
                "--max-steps", "3", "--snapshot-every", "2")
    assert train.returncode == 0, train.stdout + train.stderr
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == ["model-step000002.pt"]

    res = cli("curve", run, "--data", data, "--target-rr", "0")
    assert res.returncode == 0, res.stdout + res.stderr
    out = run / "curve" / data.name
    with (out / "curve.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [2, 3]
    assert rows[1]["model"] == str(run / "model.pt")
    assert (out / "curve.png").stat().st_size > 0
    assert "RR >= 0 % first at step 2" in res.stdout

    # the run's own hours are its logged step times summed; no --init, so the chain adds nothing
    with (run / "train_log.csv").open(newline="") as f:
        times = [float(r["time_s"]) for r in csv.DictReader(f)]
    for r, upto in zip(rows, (2, 3)):
        assert abs(float(r["own_cpu_hours"]) - round(sum(times[:upto]) / 3600, 3)) < 1e-9
        assert r["cpu_hours"] == r["own_cpu_hours"] and int(r["chain_steps"]) == 0

    # each row is what `i2pbench eval` measures for that very file
    for r in rows:
        ev_out = tmp_path / f"eval-{r['step']}"
        ev = cli("eval", "--matcher", "teacher", "--data", data, "--checkpoint", r["model"], "--out", ev_out)
        assert ev.returncode == 0, ev.stdout + ev.stderr
        mean = _summary(ev_out / "occlusion-0.00")
        for k in ("ir", "fmr", "rr", "pir"):
            assert float(r[k]) == round(100 * mean[k], 1), (r["step"], k)

    # a rerun reuses the cached predictions and writes the same table
    before = (out / "curve.csv").read_text()
    again = cli("curve", run, "--data", data)
    assert again.returncode == 0, again.stdout + again.stderr
    assert (out / "curve.csv").read_text() == before

    # a snapshot replaced since (the run trained again into its folder) is not scored from the old cache
    import shutil

    shutil.copyfile(run / "model.pt", run / "snapshots" / "model-step000002.pt")
    stale = cli("curve", run, "--data", data)
    assert stale.returncode != 0 and "holds predictions of another model" in stale.stdout
    assert "Traceback" not in stale.stdout


def test_curve_refuses_a_folder_that_is_not_a_run(tiny_synthetic, tmp_path):
    res = cli("curve", tmp_path, "--data", tiny_synthetic[0] / "out")
    assert res.returncode != 0
    assert str(tmp_path) in res.stdout and "not a training run folder" in res.stdout
    bad = cli("curve", tmp_path, "--data", tiny_synthetic[0] / "out", "--occlusion", "1.5")
    assert bad.returncode != 0 and "--occlusion" in bad.stdout
