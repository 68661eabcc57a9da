"""The model zoo: the manifest describes exactly the shipped files, each loads strictly with its
matcher, its metrics are the committed evaluations', names resolve and defaults are chosen."""

import json
import shutil

import pytest
from conftest import REDKITCHEN, REPO, need

from i2pbench.zoo import ZooError, default_entry, load_zoo, resolve_checkpoint

ZOO = load_zoo(REPO / "checkpoints" / "zoo.toml")


def test_only_the_zoo_checkpoints_are_in_the_tree_and_each_is_intact():
    files = sorted(p.name for p in (REPO / "checkpoints").glob("*.pt"))
    assert files == sorted(e.file for e in ZOO.values())
    # the zoo travels with every clone: bound what it adds (a shipped float16 checkpoint is 6-7 MB)
    assert 0 < len(files) <= 24
    assert sum((REPO / "checkpoints" / f).stat().st_size for f in files) <= 160 * 2**20
    for e in ZOO.values():
        assert e.verified_path().is_file()                        # exists, sha256 as recorded
        assert (REPO / e.experiment.split("#")[0]).is_file(), e.experiment
        assert e.steps > 0 and e.cpu_hours > 0


@pytest.mark.parametrize("name", list(ZOO))
def test_every_entry_loads_strictly_with_its_matcher(name):
    from i2pbench.matcher import create_matcher

    e = ZOO[name]
    m = create_matcher(e.matcher, checkpoint=str(e.verified_path()))   # strict load inside the plug-in
    assert m.name == e.matcher


def test_manifest_metrics_are_the_committed_evaluations():
    """metrics.<card> of every entry equals the occlusion-0 evaluation in results/<card>/<name>/."""
    checked = 0
    for e in ZOO.values():
        for card, metrics in e.metrics.items():
            (summary,) = (REPO / "results" / card / e.name / "occlusion-0.00").glob("eval-*/summary.json")
            s = json.loads(summary.read_text())
            assert s["matcher"]["checkpoint_sha256"] == e.sha256, (e.name, card)
            for key, value in metrics.items():
                assert round(100 * s["mean"][key], 1) == pytest.approx(value), (e.name, card, key)
            checked += 1
    assert checked >= 4


@pytest.mark.parametrize("name", list(ZOO))
def test_every_model_reports_the_generalisation_cards(name):
    """Every shipped model states its numbers on the views no model trains beside: the kitchen's
    frames 450-599 (7scenes-far) and synthetic-train's two test-only rooms (synthetic-unseen)."""
    assert {"7scenes-far", "synthetic-unseen"} <= set(ZOO[name].metrics), (
        f"`i2pbench results eval 7scenes-far --row {name}` (and synthetic-unseen), then `i2pbench zoo metrics`")


def test_names_resolve_and_unknown_or_altered_files_are_refused(tmp_path):
    e = ZOO["teacher-cpu-7scenes-mini-q5-lr"]
    assert resolve_checkpoint(e.name, ZOO) == e.path
    assert resolve_checkpoint(str(e.path), ZOO) == e.path          # a file is taken as it is
    with pytest.raises(ZooError, match="no zoo model of that name.*teacher-cpu-7scenes-mini-q5-lr"):
        resolve_checkpoint("teacher-nonexistent", ZOO)
    # a copy of the manifest whose file was altered: refused by its sha256
    blob = bytearray(e.path.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (tmp_path / e.file).write_bytes(bytes(blob))
    text = (REPO / "checkpoints" / "zoo.toml").read_text()
    (tmp_path / "zoo.toml").write_text(text)
    other = load_zoo(tmp_path / "zoo.toml")
    with pytest.raises(ZooError, match="altered or replaced"):
        resolve_checkpoint(e.name, other)
    with pytest.raises(ZooError, match="is missing"):
        resolve_checkpoint("teacher-cpu-synthetic-train-32k", other)
    (tmp_path / "bad.toml").write_text(text.replace('file = "teacher-cpu-7scenes-mini.pt"',
                                                    'file = "../escape.pt"'))
    with pytest.raises(ZooError, match="bare file name"):
        load_zoo(tmp_path / "bad.toml")


def test_defaults_per_matcher_and_card():
    assert default_entry("teamatch", "synthetic", ZOO).name == "teamatch-cpu-synthetic-train-32k-ft"
    assert default_entry("teacher", "7scenes-mini", ZOO).name == "teacher-cpu-7scenes-mini-q5-lr"
    assert default_entry("oracle", "synthetic", ZOO) is None        # a matcher without weights
    with pytest.raises(ZooError, match="no default teacher checkpoint for card 'rgbdv2'"):
        default_entry("teacher", "rgbdv2", ZOO)
    for card in {c for e in ZOO.values() for c in e.default_for}:   # at most one default per matcher and card
        for matcher in {e.matcher for e in ZOO.values()}:
            assert sum(card in e.default_for for e in ZOO.values() if e.matcher == matcher) <= 1


@pytest.mark.slow
def test_every_entry_re_evaluated_on_its_benchmark_gives_the_manifest_metrics(tmp_path):
    """Re-evaluates each entry with metrics on its card (prepared here from the shared frames or
    rendered) and compares with the manifest: the shipped numbers are what the files give."""
    from typer.testing import CliRunner

    from i2pbench.cli import app

    runner = CliRunner()
    prepared = {}
    for e in ZOO.values():
        for card, metrics in e.metrics.items():
            if card not in prepared:
                out = tmp_path / "data" / card
                cmd = (["prepare", "synthetic", "--protocol", card] if card.startswith("synthetic") else
                       ["prepare", "7scenes", "--raw", str(need(REDKITCHEN)), "--protocol", card])
                assert runner.invoke(app, cmd + ["--out", str(out)]).exit_code == 0
                prepared[card] = out
            run = tmp_path / "runs" / e.name
            res = runner.invoke(app, ["eval", "--matcher", e.matcher, "--checkpoint", e.name, "--data",
                                      str(prepared[card]), "--out", str(run)])
            assert res.exit_code == 0, res.output
            (summary,) = (run / "occlusion-0.00").glob("eval-*/summary.json")
            mean = json.loads(summary.read_text())["mean"]
            for key, value in metrics.items():
                assert round(100 * mean[key], 1) == pytest.approx(value, abs=0.05), (e.name, key)
    shutil.rmtree(tmp_path / "runs")
