"""`i2pbench zoo ship` / `zoo metrics`: a run folder becomes a zoo entry (float16 file, sha256,
the whole --init chain's steps and CPU hours, logs, experiment), refused runs leave nothing behind,
and metrics come only from an evaluation of that very file."""

import json
import shutil

import pytest
import torch
from conftest import REPO

from i2pbench.zoo import ZooError, load_zoo
from i2pbench.zoo_ship import set_metrics, ship_run

CLIP = "teamatch-cpu-mix-far-synthetic-ft3k-clip"   # fine-tuned from the 32k synthetic teacher (a chain)


def _zoo_copy(tmp_path):
    """A copy of the repository's manifest (no .pt files: the chain needs the entries, not the files)."""
    ck = tmp_path / "checkpoints"
    ck.mkdir()
    shutil.copyfile(REPO / "checkpoints" / "zoo.toml", ck / "zoo.toml")
    return ck / "zoo.toml"


def _fake_run(run, steps=10, planned=10, seconds=360.0, init=None, task="teacher", protocol="7scenes-mini",
              init_sha=None):
    """A run folder as the trainer writes it: model.pt (an export), run.json, train_log.csv."""
    run.mkdir(parents=True)
    model = {"w": torch.randn(4, 3), "b": torch.randn(4), "n": torch.tensor([3], dtype=torch.int64)}
    torch.save({"format": "i2pbench-teacher-1", "preset": "cpu", "config": {"hidden_dim": 4}, "model": model,
                "trained_steps": steps, "data": "data/x", "train_settings": {"lr": 1e-4}}, run / "model.pt")
    info = {"config": {"preset": "cpu", "protocol": protocol, "init": init},
            "settings": {"max_steps": planned, "seed": 1}, "task": task}
    (run / "run.json").write_text(json.dumps(info | ({"init_sha256": init_sha} if init_sha else {})))
    rows = "".join(f"{i},{seconds / steps}\n" for i in range(1, steps + 1))
    (run / "train_log.csv").write_text("step,time_s\n" + rows)
    return run


def test_shipping_the_committed_clip_run_gives_its_zoo_entry(tmp_path):
    """Real input: the committed logs of teamatch-cpu-mix-far-synthetic-ft3k-clip's run and its
    shipped weights, laid out as `experiment run` leaves them: the chain through the 32k synthetic
    teacher, the inferred experiment and the card come out as the manifest records them."""
    manifest = _zoo_copy(tmp_path)
    run = tmp_path / "runs" / "generalise-mix" / "teamatch-synth-ft-clip-s1"
    run.mkdir(parents=True)
    logs = REPO / "checkpoints" / "logs"
    for f in ("run.json", "train_log.csv"):
        shutil.copyfile(logs / f"teamatch-synth-ft-clip-generalise-mix-s1.{f}", run / f)
    shutil.copyfile(REPO / "checkpoints" / f"{CLIP}.pt", run / "model.pt")   # an export at step 3,000
    before = load_zoo(REPO / "checkpoints" / "zoo.toml")[CLIP]

    e = ship_run(run, CLIP, manifest, replace=True, experiments=REPO / "experiments")
    after = load_zoo(manifest)[CLIP]
    assert e["chain"] == "teacher-cpu-synthetic-train-32k-lr"
    for key in ("matcher", "preset", "trained_on", "steps", "cpu_hours", "experiment", "note"):
        assert getattr(after, key) == getattr(before, key), key
    assert after.metrics == {} and e["dropped_metrics"] == list(before.metrics)   # a new file: re-evaluate
    assert after.verified_path().is_file() and after.sha256 != before.sha256   # another source path inside
    assert (manifest.parent / "logs" / f"{CLIP}.train_log.csv").read_bytes() == (run / "train_log.csv").read_bytes()
    # every other entry of the manifest is left as it was, text and order
    others = [n for n in load_zoo(manifest) if n != CLIP]
    assert others == [n for n in load_zoo(REPO / "checkpoints" / "zoo.toml") if n != CLIP]
    # the committed evaluation was made with the committed file, not this one: refused
    with pytest.raises(ZooError, match="evaluated another file"):
        set_metrics(CLIP, ["7scenes-far"], manifest, REPO / "results")


def test_a_new_run_ships_float16_without_training_settings(tmp_path):
    manifest = _zoo_copy(tmp_path)
    run = _fake_run(tmp_path / "run", steps=20, planned=20, seconds=7200.0)
    exp = tmp_path / "exp.toml"
    exp.write_text("")
    e = ship_run(run, "teacher-test-tiny", manifest, experiment=str(exp), note="a test", default_for=["my-card"])
    got = load_zoo(manifest)["teacher-test-tiny"]
    assert (got.steps, got.cpu_hours, got.trained_on, got.matcher, got.default_for) == (20, 2.0, "7scenes-mini",
                                                                                        "teacher", ("my-card",))
    assert got.sha256 == e["sha256"] and got.verified_path() == manifest.parent / "teacher-test-tiny.pt"
    shipped = torch.load(got.path, weights_only=True)
    assert "train_settings" not in shipped and "data" not in shipped and shipped["trained_steps"] == 20
    assert shipped["model"]["w"].dtype == torch.float16 and shipped["model"]["n"].dtype == torch.int64
    assert not list(manifest.parent.glob(".shipping-*"))
    # listed now: a second ship of that name is refused without --replace
    with pytest.raises(ZooError, match="listed already"):
        ship_run(run, "teacher-test-tiny", manifest, experiment=str(exp))


@pytest.mark.parametrize("name, why", [("Teacher-Big", "lower-case"), ("teacher/../x", "lower-case"),
                                       ("fcgf-2d3d-tiny", "starts with its matcher")])
def test_bad_names_are_refused_before_any_file_is_written(tmp_path, name, why):
    manifest = _zoo_copy(tmp_path)
    text = manifest.read_text()
    run = _fake_run(tmp_path / "run")
    with pytest.raises(ZooError, match=why):
        ship_run(run, name, manifest, experiment=str(manifest))
    assert manifest.read_text() == text and sorted(p.name for p in manifest.parent.iterdir()) == ["zoo.toml"]


def test_unfinished_or_inconsistent_runs_are_refused(tmp_path):
    manifest = _zoo_copy(tmp_path)
    run = _fake_run(tmp_path / "run", steps=10, planned=8000)
    with pytest.raises(ZooError, match="trained 10 of its 8,000 steps"):
        ship_run(run, "teacher-half", manifest, experiment=str(manifest))
    assert ship_run(run, "teacher-half", manifest, experiment=str(manifest), unfinished=True)["steps"] == 10
    (run / "train_log.csv").write_text("step,time_s\n1,0.5\n")
    with pytest.raises(ZooError, match="ends at step 1 but model.pt holds step 10"):
        ship_run(run, "teacher-other", manifest, experiment=str(manifest), unfinished=True)
    (run / "model.pt").unlink()
    with pytest.raises(ZooError, match="model.pt: missing"):
        ship_run(run, "teacher-other", manifest, experiment=str(manifest))
    with pytest.raises(ZooError, match="not an `i2pbench experiment run` folder"):
        ship_run(_fake_run(tmp_path / "loose"), "teacher-loose", manifest, experiments=tmp_path)


def test_the_init_chain_is_followed_through_run_folders_and_zoo_files(tmp_path):
    manifest = _zoo_copy(tmp_path)
    first = _fake_run(tmp_path / "runs" / "a", steps=10, planned=10, seconds=3600.0)
    second = _fake_run(tmp_path / "runs" / "b", steps=5, planned=5, seconds=1800.0, init=str(first / "model.pt"))
    e = ship_run(second, "teacher-chained", manifest, experiment=str(manifest))
    assert (e["steps"], round(e["cpu_hours"], 2)) == (15, 1.5) and e["chain"] == str(first)
    # from a zoo file recorded by another clone's path: the entry's steps and hours are added
    zoo = load_zoo(manifest)
    base = zoo["teacher-cpu-7scenes-mini-q5-lr"]
    third = _fake_run(tmp_path / "runs" / "c", steps=5, planned=5, seconds=1800.0,
                      init=f"/elsewhere/checkpoints/{base.file}")
    e = ship_run(third, "teacher-from-zoo", manifest, experiment=str(manifest))
    assert e["steps"] == base.steps + 5 and e["cpu_hours"] == pytest.approx(base.cpu_hours + 0.5)
    # a start that is neither: refused, naming --init-from; with it, that entry is the chain
    fourth = _fake_run(tmp_path / "runs" / "d", init="/nowhere/weights.pt")
    with pytest.raises(ZooError, match="--init-from"):
        ship_run(fourth, "teacher-lost", manifest, experiment=str(manifest))
    e = ship_run(fourth, "teacher-lost", manifest, experiment=str(manifest), init_from=base.name)
    assert e["steps"] == base.steps + 10
    # the start's sha256 as the trainer recorded it is not the zoo file's now (replaced since): refused
    sixth = _fake_run(tmp_path / "runs" / "f", init=f"/elsewhere/checkpoints/{base.file}", init_sha="f" * 64)
    with pytest.raises(ZooError, match="replaced since"):
        ship_run(sixth, "teacher-replaced", manifest, experiment=str(manifest))
    seventh = _fake_run(tmp_path / "runs" / "g", init=str(first / "model.pt"), init_sha="f" * 64)
    with pytest.raises(ZooError, match="has changed since"):
        ship_run(seventh, "teacher-changed", manifest, experiment=str(manifest))
    # a file at the recorded path that is not the zoo's any more (replaced since): refused
    stale = tmp_path / "checkpoints" / base.file
    stale.write_bytes(b"not the shipped file")
    fifth = _fake_run(tmp_path / "runs" / "e", init=str(stale))
    with pytest.raises(ZooError, match="replaced since"):
        ship_run(fifth, "teacher-stale", manifest, experiment=str(manifest))


def test_a_default_card_already_taken_is_refused(tmp_path):
    manifest = _zoo_copy(tmp_path)
    run = _fake_run(tmp_path / "run")
    with pytest.raises(ZooError, match="teacher-cpu-7scenes-mini-q5-lr is teacher's default there already"):
        ship_run(run, "teacher-new", manifest, experiment=str(manifest), default_for=["7scenes-mini"])


def test_metrics_come_from_one_evaluation_of_this_file(tmp_path):
    manifest = _zoo_copy(tmp_path)
    run = _fake_run(tmp_path / "run")
    e = ship_run(run, "teacher-tiny", manifest, experiment=str(manifest))
    results = tmp_path / "results"
    with pytest.raises(ZooError, match="no evaluation"):
        set_metrics("teacher-tiny", ["card-a"], manifest, results)
    ev = results / "card-a" / "teacher-tiny" / "occlusion-0.00" / "eval-opencv-1"
    ev.mkdir(parents=True)
    summary = {"matcher": {"checkpoint_sha256": e["sha256"]}, "mean": {"ir": 0.1234, "fmr": 0.5, "rr": 0.25, "pir": 0.9}}
    (ev / "summary.json").write_text(json.dumps(summary))
    assert set_metrics("teacher-tiny", ["card-a"], manifest, results) == {
        "card-a": {"ir": 12.3, "fmr": 50.0, "rr": 25.0, "pir": 90.0}}
    assert load_zoo(manifest)["teacher-tiny"].metrics["card-a"]["rr"] == 25.0
    # a matcher without patches has no PIR (null in summary.json): the entry goes without it
    summary["mean"]["pir"] = None
    (ev / "summary.json").write_text(json.dumps(summary))
    assert set_metrics("teacher-tiny", ["card-a"], manifest, results) == {
        "card-a": {"ir": 12.3, "fmr": 50.0, "rr": 25.0}}
    summary["mean"]["rr"] = float("nan")
    (ev / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ZooError, match="no finite mean"):
        set_metrics("teacher-tiny", ["card-a"], manifest, results)
    summary["matcher"]["checkpoint_sha256"] = "0" * 64
    (ev / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ZooError, match="evaluated another file"):
        set_metrics("teacher-tiny", ["card-a"], manifest, results)
    with pytest.raises(ZooError, match="no model 'teacher-absent'"):
        set_metrics("teacher-absent", ["card-a"], manifest, results)


def test_the_command_line_ships_and_reports_refusals_in_one_line(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from i2pbench.cli import app

    manifest = _zoo_copy(tmp_path)
    monkeypatch.setenv("I2PBENCH_ZOO", str(manifest))
    run = _fake_run(tmp_path / "run", steps=10, planned=20)
    r = CliRunner().invoke(app, ["zoo", "ship", str(run), "--name", "teacher-cli", "--experiment", str(manifest)])
    assert r.exit_code == 2 and "trained 10 of its 20 steps" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["zoo", "ship", str(run), "--name", "teacher-cli", "--experiment", str(manifest),
                                 "--unfinished"])
    assert r.exit_code == 0, r.output
    assert "teacher-cli" in load_zoo(manifest) and "i2pbench zoo metrics teacher-cli" in r.output
