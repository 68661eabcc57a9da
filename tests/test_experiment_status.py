"""`i2pbench experiment status`: each arm and seed's steps, CPU hours, recent rate and hours left,
read from its run folder, the saved resume state, the zoo and the evaluations."""

from pathlib import Path

import torch
from typer.testing import CliRunner

from i2pbench.cli import app
from i2pbench.experiment import load_experiment
from i2pbench.experiment_status import RECENT_STEPS, run_status

EXP = '''
name = "st"
[[arm]]
name = "done"
trainer = "teacher"
data = "data/x"
seeds = [1]
max_steps = 4
ship = "teacher-st-done"
[[arm]]
name = "half"
trainer = "fcgf-2d3d"
data = "data/x"
seeds = [1, 2]
max_steps = 1000
ship = "fcgf-2d3d-st-s{seed}"
[evaluation]
data = "data/x"
'''


def _run(folder: Path, seconds: list[float], exported_steps: int | None = None):
    folder.mkdir(parents=True)
    rows = "".join(f"{i + 1},{t}\n" for i, t in enumerate(seconds))
    (folder / "train_log.csv").write_text("step,time_s\n" + rows)
    if exported_steps is not None:
        torch.save({"trained_steps": exported_steps, "model": {}}, folder / "model.pt")


def test_status_reads_steps_hours_rate_saved_state_zoo_and_evaluations(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "st.toml").write_text(EXP)
    exp = load_experiment(tmp_path / "st.toml")
    root = Path("runs/st")
    _run(root / "done-s1", [3600.0] * 4, exported_steps=4)
    # 300 steps: the first 100 slow, the last 200 (the rate's window) at 2 s
    _run(root / "half-s1", [10.0] * 100 + [2.0] * RECENT_STEPS, exported_steps=300)
    _run(Path("checkpoints/in-progress/st/half-s1"), [1.0] * 250)                  # an older saved state
    summary = root / "eval" / "done-s1" / "occlusion-0.00" / "eval-opencv-0"
    summary.mkdir(parents=True)
    (summary / "summary.json").write_text("{}")
    for card in ("x", "y"):     # the shipped model's committed evaluations (x is the experiment's card too)
        page = Path("results") / card / "teacher-st-done" / "occlusion-0.00" / "eval-opencv-0"
        page.mkdir(parents=True)
        (page / "summary.json").write_text("{}")
    (Path("results") / "z" / "fcgf-2d3d-st-s1" / "occlusion-0.00").mkdir(parents=True)   # no summary

    rows = {f"{r.arm}-s{r.seed}": r for r in run_status(exp, zoo={"teacher-st-done": object()})}
    done, half, fresh = rows["done-s1"], rows["half-s1"], rows["half-s2"]
    assert (done.state, done.logged_steps, done.cpu_hours, done.remaining_h) == ("shipped", 4, 4.0, 0.0)
    assert done.shipped and done.zoo_name == "teacher-st-done" and done.evaluated == ["x", "y"]
    assert half.state == "training" and half.logged_steps == 300 and not half.shipped
    assert abs(half.cpu_hours - (100 * 10 + 200 * 2) / 3600) < 1e-9
    assert half.s_per_step == 2.0 and abs(half.remaining_h - 700 * 2 / 3600) < 1e-9
    assert half.saved_step == 250 and half.zoo_name == "fcgf-2d3d-st-s1" and half.evaluated == []
    assert (fresh.state, fresh.logged_steps, fresh.s_per_step, fresh.remaining_h) == ("not started", 0, None, None)

    # the command prints the table and the hours left; an unknown arm is refused by name
    from i2pbench import cli

    monkeypatch.setattr(cli.console, "width", 220)   # the whole table on one line per run
    res = CliRunner().invoke(app, ["experiment", "status", "st.toml"])
    assert res.exit_code == 0, res.output
    assert "half-s1" in res.output and "300 / 1,000" in res.output and "fcgf-2d3d-st-s2 (not yet)" in res.output
    assert "2 run(s) to train: 0.4 CPU h left" in res.output and "1 not started" in res.output
    bad = CliRunner().invoke(app, ["experiment", "status", "st.toml", "--arm", "nope"])
    assert bad.exit_code != 0 and "no arm nope" in bad.output
