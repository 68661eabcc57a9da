"""Experiments as files: checked on load, run end to end (train -> eval -> report), resumed
without retraining, stopped by their time budget; the shipped experiment files all parse."""

import json
import shutil
from pathlib import Path

import pytest
from conftest import REPO
from typer.testing import CliRunner

from i2pbench.cli import app
from i2pbench.experiment import ExperimentError, load_experiment, train_command
from i2pbench.files import file_sha256
from i2pbench.zoo import load_zoo

runner = CliRunner()


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_the_shipped_experiments_parse_and_name_real_trainers():
    from i2pbench.training import trainer_task

    files = sorted((REPO / "experiments").glob("*.toml"))
    assert files
    for f in files:
        exp = load_experiment(f)
        for arm in exp.arms:
            trainer_task(arm.trainer)        # an unknown trainer raises


def test_bad_files_are_refused_with_the_reason(tmp_path):
    base = 'name = "x"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "d"\nseeds = [1]\nmax_steps = 2\n'
    cases = {
        base + "sedes = 1\n": "did you mean seeds",
        base.replace("seeds = [1]", "seeds = []"): "non-empty list",
        base.replace("max_steps = 2", "max_steps = 0"): "positive integer",
        base + '[[arm]]\nname = "b"\ntrainer = "teamatch"\ndata = "d"\nseeds = [2]\nmax_steps = 1\ninit = "arm:a"\n':
            "not all trained by arm 'a'",
        base + '[[arm]]\nname = "b"\ntrainer = "teamatch"\ndata = "d"\nseeds = [1]\nmax_steps = 1\ninit = "arm:c"\n':
            "must name an earlier arm",
        base + '[report]\ndelta_against = "zzz"\n': "is not an arm",
        base + '[report]\npublished = "yes"\n': "published must be true or false",
        base.replace('name = "x"', 'name = "../x"'): "plain folder name",
        base + "[arm.settings]\nthreds = 1\n": "did you mean threads",
    }
    for i, (text, message) in enumerate(cases.items()):
        with pytest.raises(ExperimentError, match=message):
            load_experiment(_write(tmp_path / f"{i}.toml", text))


def test_an_experiment_trains_evaluates_reports_and_resumes(tiny_synthetic, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    data = tiny_synthetic[2].out
    f = _write(tmp_path / "tiny.toml", f'''
name = "tiny"
[[arm]]
name = "teacher"
trainer = "teacher"
data = "{data}"
seeds = [1]
max_steps = 2
params = {{ max_points_train = 1500, image_hw = "120,160" }}
settings = {{ workers = 0, val_pairs = 0, threads = 1 }}
ship = "teacher-tiny"

[[arm]]
name = "teamatch"
trainer = "teamatch"
ship = "teamatch-tiny-s{{seed}}"
ship_note = "TeaMatch from the tiny teacher"
data = "{data}"
seeds = [1]
max_steps = 1
init = "arm:teacher"
params = {{ max_points_train = 1500, image_hw = "120,160" }}
settings = {{ workers = 0, val_pairs = 0, threads = 1 }}

[evaluation]
occlusion = [0.3]

[report]
delta_against = "teacher"
''')
    exp = load_experiment(f)
    assert "--init" in train_command(exp, exp.arms[1], 1) and "runs/tiny/teacher-s1/model.pt" in \
        " ".join(train_command(exp, exp.arms[1], 1))
    res = runner.invoke(app, ["experiment", "run", str(f)])
    assert res.exit_code == 0, res.output
    report = tmp_path / "runs" / "tiny" / "report"
    assert {"table2_summary.tex", "table7_occlusion.tex", "table_delta.tex"} <= {p.name for p in report.iterdir()}
    run = json.loads((tmp_path / "runs" / "tiny" / "teamatch-s1" / "run.json").read_text())
    assert run["config"]["init"].endswith("runs/tiny/teacher-s1/model.pt")
    teacher_pt = tmp_path / "runs" / "tiny" / "teacher-s1" / "model.pt"
    assert run["init_sha256"] == file_sha256(teacher_pt)       # the start's content, not only its path
    stamp = teacher_pt.stat().st_mtime_ns
    again = runner.invoke(app, ["experiment", "run", str(f)])       # finished arms are not trained again
    assert again.exit_code == 0, again.output
    assert " train " not in again.output
    assert teacher_pt.stat().st_mtime_ns == stamp
    # a longer budget resumes the TeaMatch arm: run.json is rewritten and keeps the start's sha256
    _write(f, f.read_text().replace("max_steps = 1\n", "max_steps = 2\n"))
    longer = runner.invoke(app, ["experiment", "run", str(f), "--arm", "teamatch", "--train-only"])
    assert longer.exit_code == 0, longer.output
    resumed = json.loads((tmp_path / "runs" / "tiny" / "teamatch-s1" / "run.json").read_text())
    assert resumed["settings"]["max_steps"] == 2 and resumed["init_sha256"] == run["init_sha256"]
    # `experiment ship` ships both under their `ship` names; TeaMatch's chain runs back through the
    # teacher arm's folder (2 + 2 steps)
    (tmp_path / "ck").mkdir()
    monkeypatch.setenv("I2PBENCH_ZOO", str(tmp_path / "ck" / "zoo.toml"))
    shipped = runner.invoke(app, ["experiment", "ship", str(f)])
    assert shipped.exit_code == 0, shipped.output
    zoo = load_zoo(tmp_path / "ck" / "zoo.toml")
    assert list(zoo) == ["teacher-tiny", "teamatch-tiny-s1"]
    assert (zoo["teacher-tiny"].steps, zoo["teamatch-tiny-s1"].steps) == (2, 4)
    assert zoo["teamatch-tiny-s1"].experiment == "tiny.toml#teamatch-s1"
    assert zoo["teamatch-tiny-s1"].note == "TeaMatch from the tiny teacher"
    again = runner.invoke(app, ["experiment", "ship", str(f)])   # listed already: said, left, exit 3
    assert again.exit_code == 3 and again.output.count("listed in") == 2
    shutil.rmtree(tmp_path / "runs" / "tiny" / "teacher-s1")       # shipped from a run no longer here
    gone = runner.invoke(app, ["experiment", "ship", str(f), "--arm", "teacher"])
    assert gone.exit_code == 3 and "listed in" in gone.output and "no model yet" not in gone.output


def test_a_spent_time_budget_stops_and_says_how_to_continue(tmp_path, tiny_synthetic):
    f = _write(tmp_path / "b.toml", f'name = "b"\n[[arm]]\nname = "a"\ntrainer = "teacher"\n'
               f'data = "{tiny_synthetic[2].out}"\nseeds = [1]\nmax_steps = 5\n')
    res = runner.invoke(app, ["experiment", "run", str(f), "--time-budget", "0.1"])
    assert res.exit_code == 3 and "continue with the same command" in res.output


def test_ablation_star_runs_every_ablation_the_trainer_declares(tmp_path):
    from i2pbench_matchers.teamatch.config import ABLATIONS

    exp = load_experiment(REPO / "experiments" / "teamatch-ablations-7scenes-mini.toml")
    tm = [a for a in exp.arms if a.trainer == "teamatch"]
    assert [a.ablation for a in tm] == list(ABLATIONS)          # the config's own names, none copied
    assert all("--ablation" in train_command(exp, a, 1) for a in tm)
    f = _write(tmp_path / "x.toml", 'name = "x"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "d"\n'
               'seeds = [1]\nmax_steps = 2\nablation = "*"\n')
    with pytest.raises(ExperimentError, match="declares no ablations"):
        load_experiment(f)


def test_mix_and_several_evaluation_cards_reach_the_commands(tmp_path):
    from i2pbench.experiment import eval_cards, eval_command, report_command

    f = _write(tmp_path / "m.toml", 'name = "m"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "data/far"\n'
               'seeds = [1]\nmax_steps = 2\nmix = ["data/synthetic-train:2", "data/other"]\n'
               '[evaluation]\ndata = ["data/far", "data/7scenes-mini"]\n[report]\npublished = true\n')
    exp = load_experiment(f)
    cmd = train_command(exp, exp.arms[0], 1)
    assert cmd[cmd.index("--mix") + 1] == "data/synthetic-train:2" and cmd.count("--mix") == 2
    cards = eval_cards(exp)
    assert [c[0] for c in cards] == ["data/far", "data/7scenes-mini"]
    for data, evals, report in cards:
        ev = eval_command(exp, exp.arms[0], 1, (data, evals, report))
        assert ev[ev.index("--data") + 1] == data and ev[ev.index("--out") + 1] == str(evals / "a-s1")
        assert evals.name == Path(data).name and report.name == Path(data).name
        rep = report_command(exp, (data, evals, report))
        assert rep[rep.index("--out") + 1] == str(report) and f"{evals / 'a-s1'}:a" in rep and "--reported" in rep
    # one card keeps the plain layout
    one = load_experiment(_write(tmp_path / "o.toml", 'name = "o"\n[[arm]]\nname = "a"\ntrainer = "teacher"\n'
                                 'data = "d"\nseeds = [1]\nmax_steps = 2\n'))
    assert eval_cards(one) == [("d", one.root / "eval", one.root / "report")]
    for bad, message in (('mix = "data/x"', "must be a list"),
                         ('[evaluation]\ndata = ["a/x", "b/x"]', "distinct names")):
        text = 'name = "b"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "d"\nseeds = [1]\nmax_steps = 2\n'
        with pytest.raises(ExperimentError, match=message):
            load_experiment(_write(tmp_path / "bad.toml", text + bad + "\n"))


def test_arm_selection_runs_only_the_named_arms(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from i2pbench.experiment import select_arms

    text = ('name = "sel"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "d"\nseeds = [1]\nmax_steps = 2\n'
            '[[arm]]\nname = "b"\ntrainer = "teacher"\ndata = "d"\nseeds = [1]\nmax_steps = 2\n'
            '[[arm]]\nname = "c"\ntrainer = "teamatch"\ndata = "d"\nseeds = [1]\nmax_steps = 2\ninit = "arm:a"\n'
            '[report]\ndelta_against = "a"\n')
    exp = load_experiment(_write(tmp_path / "sel.toml", text))
    assert select_arms(exp, []) is exp
    only_b = select_arms(exp, ["b"])
    assert [a.name for a in only_b.arms] == ["b"] and "delta_against" not in only_b.report
    res = runner.invoke(app, ["experiment", "run", str(tmp_path / "sel.toml"), "--arm", "b", "--dry-run"])
    assert res.exit_code == 0, res.output
    trains = [line for line in res.output.splitlines() if " train " in line]
    assert len(trains) == 1 and "runs/sel/b-s1" in trains[0]
    assert "runs/sel/eval/a-s1" not in res.output and "runs/sel/eval/b-s1" in res.output
    with pytest.raises(ExperimentError, match="no arm zz; its arms: a, b, c"):
        select_arms(exp, ["zz"])
    with pytest.raises(ExperimentError, match="starts from arm a, which is not selected"):
        select_arms(exp, ["c"])
    assert [a.name for a in select_arms(exp, ["a", "c"]).arms] == ["a", "c"]


def _tiny_arm(data, steps: int) -> str:
    return (f'name = "t"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "{data}"\nseeds = [1]\nmax_steps = {steps}\n'
            'params = { max_points_train = 1500, image_hw = "120,160" }\n'
            'settings = { workers = 0, val_pairs = 0, threads = 1, checkpoint_every = 1 }\n')


def test_train_only_stops_before_the_evaluation(tiny_synthetic, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    f = _write(tmp_path / "t.toml", _tiny_arm(tiny_synthetic[2].out, 1))
    dry = runner.invoke(app, ["experiment", "run", str(f), "--train-only", "--dry-run"])
    assert dry.exit_code == 0 and " train " in dry.output and " eval " not in dry.output
    res = runner.invoke(app, ["experiment", "run", str(f), "--train-only"])
    assert res.exit_code == 0, res.output
    assert "without --train-only evaluates" in res.output
    assert (tmp_path / "runs" / "t" / "a-s1" / "model.pt").is_file()
    assert not (tmp_path / "runs" / "t" / "report").exists()
    assert not list((tmp_path / "runs" / "t" / "a-s1").glob("eval*"))


def test_sigterm_to_the_experiment_stops_its_trainings_saved_and_the_same_command_continues(tiny_synthetic,
                                                                                            tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from i2pbench.experiment import trained_steps

    f = _write(tmp_path / "t.toml", _tiny_arm(tiny_synthetic[2].out, 400))
    cmd = [sys.executable, "-m", "i2pbench.cli", "experiment", "run", str(f), "--train-only"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log = tmp_path / "runs" / "t" / "a-s1" / "train_log.csv"
    t0 = time.monotonic()
    while not (log.is_file() and len(log.read_text().splitlines()) >= 3):
        assert proc.poll() is None and time.monotonic() - t0 < 120, "training did not start"
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)            # the experiment only, as `kill PID` does
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 3, out
    assert "stopped (SIGTERM)" in out and "continue with the same command" in out and "failed" not in out
    reached = trained_steps(tmp_path / "runs" / "t" / "a-s1")
    assert 2 <= reached < 400
    # no training is left running: the log does not grow any more
    rows = len(log.read_text().splitlines())
    time.sleep(2)
    assert len(log.read_text().splitlines()) == rows == reached + 1
    # the same command, with a budget just past the step reached, resumes and finishes
    _write(f, _tiny_arm(tiny_synthetic[2].out, reached + 1))
    again = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "--resume" in again.stdout and trained_steps(tmp_path / "runs" / "t" / "a-s1") == reached + 1


def test_every_zoo_model_is_named_by_the_arm_that_trains_it():
    """zoo.toml's `experiment = FILE#ARM-sSEED` and the arm's `ship` name point at each other, so
    `i2pbench experiment ship FILE` makes exactly the zoo's models."""
    zoo = load_zoo(REPO / "checkpoints" / "zoo.toml")
    declared = {}
    for path in sorted((REPO / "experiments").glob("*.toml")):
        exp = load_experiment(path)
        for arm in exp.arms:
            for seed, name in arm.shipped_models():
                declared[name] = f"experiments/{path.name}#{arm.name}-s{seed}"
    for e in zoo.values():
        assert declared.get(e.name) == e.experiment, (e.name, e.experiment, declared.get(e.name))


@pytest.mark.parametrize("ship, why", [('"Teacher-X"', "must be a zoo name"), ('"fcgf-2d3d-x"', "starting with"),
                                       ("3", "must be a string")])
def test_a_bad_ship_name_is_refused_on_load(tmp_path, ship, why):
    f = _write(tmp_path / "s.toml", f'name = "s"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "d"\n'
               f'seeds = [1]\nmax_steps = 5\nship = {ship}\n')
    with pytest.raises(ExperimentError, match=why):
        load_experiment(f)


def test_an_arm_not_finished_here_is_said_and_left(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("I2PBENCH_ZOO", str(tmp_path / "zoo.toml"))
    f = _write(tmp_path / "s.toml", 'name = "s"\n[[arm]]\nname = "a"\ntrainer = "teacher"\ndata = "d"\n'
               'seeds = [1, 2]\nmax_steps = 5\nship = "teacher-s-s{seed}"\n')
    res = runner.invoke(app, ["experiment", "ship", str(f)])
    assert res.exit_code == 3 and "teacher-s-s1: runs/s/a-s1 has no model yet" in res.output
    assert "teacher-s-s2" in res.output and not (tmp_path / "zoo.toml").exists()
