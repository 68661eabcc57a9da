import json

from typer.testing import CliRunner

from i2pbench.cli import app

from helpers import fixture_sequence

runner = CliRunner()


def test_protocols_listed():
    res = runner.invoke(app, ["protocols"])
    assert res.exit_code == 0 and "7scenes-mini" in res.output and "rgbdv2" in res.output


def test_missing_root_is_a_clear_error(tmp_path):
    res = runner.invoke(app, ["prepare", "7scenes", "--raw", str(tmp_path / "absent"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "does not exist" in res.output and "absent" in res.output


def test_wrong_layout_is_a_clear_error(tmp_path):
    (tmp_path / "raw").mkdir()
    res = runner.invoke(app, ["prepare", "rgbdv2", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "rgbd-scenes-v2-scene_XX" in res.output


def test_prepare_and_contact_sheet(tmp_path, format_fixture):
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(50))
    res = runner.invoke(app, ["prepare", "7scenes", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "o"),
                              "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "pairs train" in res.output
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["fragments"]["written"] == 2
    res = runner.invoke(app, ["contact-sheet", "--data", str(tmp_path / "o"), "--out", str(tmp_path / "sheet.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "sheet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_on_an_empty_split_is_a_clear_error(tmp_path, format_fixture):
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(50))
    assert runner.invoke(app, ["prepare", "7scenes", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "o"),
                               "--workers", "1"]).exit_code == 0
    res = runner.invoke(app, ["eval", "--matcher", "random", "--data", str(tmp_path / "o"), "--split", "test",
                              "--out", str(tmp_path / "e")])
    assert res.exit_code == 2 and "has no pairs" in res.output
    res = runner.invoke(app, ["eval", "--matcher", "randon", "--data", str(tmp_path / "o"), "--split", "train",
                              "--out", str(tmp_path / "e")])
    assert res.exit_code == 2 and "did you mean random" in res.output
