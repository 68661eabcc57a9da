"""Declared parameters: unknown names and wrong types fail before any work; values are cast."""

import pytest
from typer.testing import CliRunner

from i2pbench.cli import app
from i2pbench.matcher import create_matcher
from i2pbench.params import ParamError, cast_value

runner = CliRunner()


def test_the_caster():
    assert cast_value(bool, "false") is False and cast_value(bool, "1") is True
    assert cast_value(int, 3.0) == 3 and cast_value(float, "0.5") == 0.5
    assert cast_value(tuple[int, ...], "9,24,34,35") == (9, 24, 34, 35)
    assert cast_value(tuple[int, int], [24, 32]) == (24, 32)
    assert cast_value(int | None, "none") is None and cast_value(float | None, "0.75") == 0.75
    for tp, value in ((int, "abc"), (int, 1.5), (bool, "maybe"), (float, "nan"), (float, "inf"),
                      (tuple[int, int], "1,2,3"), (int, True)):
        with pytest.raises(ParamError, match="expected"):
            cast_value(tp, value, "x")


def test_matchers_check_their_parameters():
    with pytest.raises(ParamError, match="did you mean outlier_ratio"):
        create_matcher("oracle", outlier_ratoi=0.5)
    with pytest.raises(ParamError, match="did you mean pixel_noise_px"):
        create_matcher("oracle", pixel_noise=3)
    with pytest.raises(ParamError, match="outlier_ratio must be in"):
        create_matcher("oracle", outlier_ratio=1.5)
    with pytest.raises(ParamError, match="expected int"):
        create_matcher("random", count="many")
    with pytest.raises(ParamError, match="precision must be fp32 or bf16"):
        create_matcher("teacher", precision="fp16")
    m = create_matcher("teacher", neighbor_limits="9,24,34,35", depth_mask="false", fine_threshold="0.5")
    assert m.params == {"neighbor_limits": (9, 24, 34, 35), "depth_mask": False, "fine_threshold": 0.5}
    assert m.opts.preset == "paper" and m.opts.max_points is None


def test_eval_refuses_a_typo_before_any_work_and_lists_parameters(tmp_path):
    res = runner.invoke(app, ["eval", "--matcher", "oracle", "--param", "outlier_ratoi=0.5", "--data",
                              str(tmp_path / "nodata"), "--out", str(tmp_path / "run")])
    assert res.exit_code == 2 and "did you mean outlier_ratio" in res.output and not (tmp_path / "run").exists()
    res = runner.invoke(app, ["matchers", "--params", "oracle"])
    assert res.exit_code == 0 and "pixel_noise_px" in res.output and "outlier_ratio" in res.output
    res = runner.invoke(app, ["matchers", "--params", "oracel"])
    assert res.exit_code == 2 and "did you mean oracle" in res.output


def test_trainer_parameters_are_checked_with_suggestions(tiny_synthetic):
    from i2pbench_matchers.matr.train_teacher import TeacherTask

    data = tiny_synthetic[0] / "out"
    with pytest.raises(ParamError, match="did you mean max_points_train"):
        TeacherTask(data, "cpu", {"max_point_train": 3})
    with pytest.raises(ParamError, match="expected int"):
        TeacherTask(data, "cpu", {"max_points_train": "abc"})
    t = TeacherTask(data, "cpu", {"max_points_train": "1500", "coarse_negative_rule": "fixed", "photometric": 1})
    assert t.cfg.max_points_train == 1500 and t.loss_cfg.coarse_negative_rule == "fixed"
    assert t.sample_cfg.photometric == 1.0
