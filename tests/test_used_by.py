"""The used-by commands run as written: left-out options are chosen (and said), several choices
are refused with the list, `report` alone reports every evaluated run, `prepare` says where the
data comes from."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from i2pbench.cli import app

runner = CliRunner()


@pytest.fixture
def workdir(tiny_synthetic, tmp_path, monkeypatch):
    """A fresh working folder holding one prepared folder, data/synthetic (the tiny card)."""
    shutil.copytree(tiny_synthetic[2].out, tmp_path / "data" / "synthetic", ignore=shutil.ignore_patterns("cache"))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_eval_then_report_with_defaults(workdir):
    res = runner.invoke(app, ["eval", "--matcher", "oracle", "--occlusion", "0.2"])
    assert res.exit_code == 0, res.output
    assert "data: data/synthetic (the one prepared folder under data/)" in res.output
    assert "output: runs/oracle-synthetic" in res.output
    assert list((workdir / "runs" / "oracle-synthetic" / "occlusion-0.20").glob("eval-*/summary.json"))
    rep = runner.invoke(app, ["report", "--no-figures"])
    assert rep.exit_code == 0, rep.output
    assert "reporting 1 evaluated run(s) under runs/: synthetic: oracle-synthetic" in rep.output
    table7 = (workdir / "reports" / "latest" / "table7_occlusion.tex").read_text()
    assert "oracle-synthetic" in table7 and "0.2" in table7


def test_a_learned_matcher_gets_the_zoo_default_for_the_card(workdir):
    res = runner.invoke(app, ["predict", "--matcher", "teamatch", "--out", "runs/tm"])
    assert res.exit_code == 0, res.output
    assert "checkpoint: teamatch-cpu-synthetic-train-32k-ft" in res.output
    cfg = json.loads((workdir / "runs" / "tm" / "occlusion-0.00" / "run.json").read_text())["config"]
    from i2pbench.zoo import load_zoo

    assert cfg["matcher"]["checkpoint_sha256"] == load_zoo()["teamatch-cpu-synthetic-train-32k-ft"].sha256


def test_several_or_no_prepared_folders(workdir, tiny_synthetic):
    shutil.copytree(tiny_synthetic[2].out, workdir / "data" / "other", ignore=shutil.ignore_patterns("cache"))
    res = runner.invoke(app, ["eval", "--matcher", "oracle"])
    assert res.exit_code == 2 and "several prepared folders" in res.output and "data/other" in res.output
    assert not (workdir / "runs").exists()
    shutil.rmtree(workdir / "data")
    res = runner.invoke(app, ["train", "teacher", "--max-steps", "1"])
    assert res.exit_code == 2 and "i2pbench prepare synthetic" in res.output


def test_train_teamatch_starts_from_the_zoo_teacher(workdir):
    # the model is the zoo teacher's (its configuration: no --param that changes it)
    res = runner.invoke(app, ["train", "teamatch", "--max-steps", "1", "--workers", "0", "--val-pairs", "0"])
    assert res.exit_code == 0, res.output
    assert "init: teacher-cpu-synthetic-train-32k-lr" in res.output and "output: runs/teamatch-synthetic" in res.output
    run = json.loads((workdir / "runs" / "teamatch-synthetic" / "run.json").read_text())
    assert run["config"]["init"].endswith("teacher-cpu-synthetic-train-32k-lr.pt")
    scratch = runner.invoke(app, ["train", "teamatch", "--scratch", "--max-steps", "1", "--out", "runs/s",
                                  "--workers", "0", "--val-pairs", "0", "--param", "max_points_train=1500"])
    assert scratch.exit_code == 0, scratch.output
    assert json.loads((workdir / "runs" / "s" / "run.json").read_text())["config"]["init"] is None


def test_prepare_says_where_the_raw_data_is(tmp_path, monkeypatch):
    monkeypatch.delenv("I2PBENCH_DATA", raising=False)
    res = runner.invoke(app, ["prepare", "7scenes"])
    assert res.exit_code == 2 and "I2PBENCH_DATA" in res.output
    monkeypatch.setenv("I2PBENCH_DATA", str(tmp_path))
    res = runner.invoke(app, ["prepare", "7scenes"])
    assert res.exit_code == 2 and "7-Scenes" in res.output and "microsoft.com" in res.output


@pytest.mark.slow
def test_the_used_by_commands_as_written_end_in_tables(tmp_path, monkeypatch):
    """`i2pbench prepare synthetic`, `i2pbench eval --matcher teamatch --occlusion 0.2,0.4,0.6`,
    `i2pbench report`, exactly so, in an empty folder (the zoo is found beside the package)."""
    monkeypatch.chdir(tmp_path)
    for cmd in ("prepare synthetic", "eval --matcher teamatch --occlusion 0.2,0.4,0.6", "report"):
        res = runner.invoke(app, cmd.split())
        assert res.exit_code == 0, (cmd, res.output)
    tables = {p.name for p in (tmp_path / "reports" / "latest").glob("*.tex")}
    assert {"table1_per_scene.tex", "table2_summary.tex", "table7_occlusion.tex", "table9_efficiency.tex"} <= tables
    assert "0.6" in (tmp_path / "reports" / "latest" / "table7_occlusion.tex").read_text()
