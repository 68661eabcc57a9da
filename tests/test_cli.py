import json

from helpers import fixture_sequence
from typer.testing import CliRunner

from i2pbench.cli import app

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


def test_synthetic_folder_of_another_card_version_is_a_clear_error(tmp_path):
    """A folder rendered by an older card (v1.0 of the demo's card had no fine detail) is refused with
    one line naming the folder and the setting that differs, before anything is rendered."""
    from dataclasses import asdict

    from i2pbench.datasets.synthetic import SyntheticConfig
    from i2pbench.protocol import load_protocol

    raw = tmp_path / "synthetic" / "raw"
    raw.mkdir(parents=True)
    old = asdict(SyntheticConfig.from_protocol(load_protocol("synthetic"))) | {"detail": 0.0}
    (raw / "synthetic.json").write_text(json.dumps(old))
    res = runner.invoke(app, ["prepare", "synthetic", "--out", str(tmp_path / "synthetic"), "--workers", "1"])
    assert res.exit_code == 2, res.output
    assert "detail: 0.0 there, 1.0 asked" in res.output and "delete the folder" in res.output
    assert "Traceback" not in res.output and not (raw / "room00").exists()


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


def test_bad_eval_options_fail_before_any_work(tmp_path):
    """Options are checked before a single prediction is made: nothing is written."""
    base = ["eval", "--matcher", "random", "--data", str(tmp_path / "nodata"), "--out", str(tmp_path / "e")]
    (tmp_path / "file").write_text("x")
    cases = [
        (["--occlusion", "-0.1"], "outside [0, 1)"), (["--occlusion", "nan"], "outside [0, 1)"),
        (["--occlusion", "1"], "outside [0, 1)"), (["--occlusion", "1.5"], "outside [0, 1)"),
        (["--occlusion", "abc"], "not a number"), (["--solver", "foo"], "--solver 'foo'"),
        (["--shard", "abc"], "--shard wants i/n"), (["--ransac-seeds", "0"], "--ransac-seeds"),
        (["--checkpoint", str(tmp_path)], "is a directory"), (["--device", "tpu"], "--device 'tpu'"),
    ]
    import torch

    if not torch.cuda.is_available():
        cases.append((["--device", "cuda"], "no CUDA device"))
    for extra, message in cases:
        res = runner.invoke(app, base + extra)
        assert res.exit_code == 2 and message in res.output, (extra, res.output)
        assert res.exception is None or isinstance(res.exception, SystemExit), (extra, res.exception)
    assert not (tmp_path / "e").exists()
    res = runner.invoke(app, ["eval", "--matcher", "random", "--data", str(tmp_path / "nodata"),
                              "--out", str(tmp_path / "file")])
    assert res.exit_code == 2 and "not a folder" in res.output
    res = runner.invoke(app, ["evaluate", "--run", str(tmp_path / "missing")])
    assert res.exit_code == 2 and "not a run folder" in res.output


def test_outputs_that_cannot_be_written_are_clear_errors(tmp_path, format_fixture):
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(4))
    (tmp_path / "afile").write_text("x")
    res = runner.invoke(app, ["prepare", "7scenes", "--raw", str(tmp_path / "raw"), "--out",
                              str(tmp_path / "afile" / "sub"), "--workers", "1"])
    assert res.exit_code == 2 and "afile" in res.output, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    res = runner.invoke(app, ["train", "teacher", "--data", str(tmp_path / "nodata"), "--out", str(tmp_path / "afile")])
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit)


def test_bench_prepare_and_synthetic_print_their_figures(tmp_path, format_fixture):
    """The benchmark commands run end to end on tiny inputs (a card override included) and print rates."""
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(4))
    res = runner.invoke(app, ["bench", "prepare", "--raw", str(tmp_path / "raw"), "--protocol", "7scenes",
                              "--repeats", "1", "--workers", "1", "--fusion", "tsdf"])
    assert res.exit_code == 0, res.output
    assert "prepare 7scenes (tsdf), 4 frames" in res.output and "frames/s" in res.output
    res = runner.invoke(app, ["bench", "synthetic", "--frames", "2", "--repeats", "1", "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "median" in res.output and "frames/s" in res.output
