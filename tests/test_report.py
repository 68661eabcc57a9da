"""Reports from two oracle runs: LaTeX that compiles, figures, and the protocol guard."""

import json
import os
import shutil
import subprocess

import pytest

from i2pbench.evaluate import evaluate
from i2pbench.predict import predict
from i2pbench.report import ReportError, write_report


@pytest.fixture(scope="module")
def two_runs(tiny_synthetic, tmp_path_factory):
    data = tiny_synthetic[2].out
    root = tmp_path_factory.mktemp("runs")
    for name, params in (("exact", {}), ("outliers", {"outlier_ratio": 0.7})):
        for occ in (0.0, 0.4):
            run = predict(data, "oracle", root / name / f"occlusion-{occ:.2f}", params=params, occlusion=occ,
                          show_progress=False)
            evaluate(run, show_progress=False)
    return root


def test_tables_and_figures(two_runs, tmp_path):
    written = write_report([(two_runs / "exact", None), (two_runs / "outliers", "oracle 70% outliers")], tmp_path)
    names = {p.name for p in written}
    assert {"table1_per_scene.tex", "table2_summary.tex", "table3_comparison.tex", "table7_occlusion.tex",
            "table9_efficiency.tex", "occlusion.png", "rre_rte_cdf.png"} <= names
    assert any(n.startswith("correspondences_") for n in names)
    t7 = (tmp_path / "table7_occlusion.tex").read_text()
    assert r"\toprule" in t7 and "0.4" in t7 and "oracle 70\\% outliers" in t7 and r"$\dagger$" in t7
    for p in written:
        if p.suffix == ".png":
            assert p.read_bytes()[:4] == b"\x89PNG"
    if shutil.which("pdflatex") is None:
        if os.environ.get("I2PBENCH_REQUIRE_LATEX") == "1":   # scripts/test.sh installs it: CI never skips
            pytest.fail("pdflatex missing although scripts/test.sh should have installed texlive-latex-recommended")
        pytest.skip("pdflatex not installed (apt-get install texlive-latex-recommended)")
    doc = tmp_path / "all.tex"
    doc.write_text("\\documentclass{article}\\usepackage{booktabs}\\begin{document}\n"
                   + "".join(f"\\input{{{p.stem}}}\n" for p in written if p.suffix == ".tex") + "\\end{document}\n")
    res = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout[-2000:]


def test_bold_marks_the_best_non_oracle_value(two_runs, tmp_path):
    from i2pbench.report import _table

    text = _table("c", "l", ["IR"], [("a", [10.0], False), ("b", [20.0], False), ("oracle", [99.0], True)],
                  ["max"], [1])
    assert r"\textbf{20.0}" in text and r"\textbf{99.0}" not in text


def test_mixed_protocol_versions_are_refused(two_runs, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(two_runs / "exact", other)
    for s in other.rglob("summary.json"):
        d = json.loads(s.read_text())
        if "protocol" in d and "settings" in d:
            d["protocol"]["version"] = "9.9"
            s.write_text(json.dumps(d))
    with pytest.raises(ReportError, match="different protocols"):
        write_report([(two_runs / "exact", None), (other, "other")], tmp_path / "out", figures=False)


def test_learning_curves_add_a_panel_for_regulariser_terms(tmp_path):
    import matplotlib.image as mpimg
    import pandas as pd

    from i2pbench.report_figures import learning_curves

    steps = list(range(1, 31))
    base = {"step": steps, "loss": [2.0 - s / 100 for s in steps], "coarse": [0.9] * 30, "fine": [1.0] * 30,
            "fine_recall": [s / 300 for s in steps]}
    runs = []
    for name, extra in (("teacher", {}), ("teamatch", {"teach_corr": [0.01] * 30, "teach_inlier": [0.9] * 30,
                                                       "teach_skipped": [0.0] * 30})):
        run = tmp_path / name
        run.mkdir()
        pd.DataFrame(base | extra).to_csv(run / "train_log.csv", index=False)
        pd.DataFrame({"step": [30], "ir": [0.01], "fmr": [0.0], "rr": [0.0], "pir": [0.05]}).to_csv(run / "val.csv", index=False)
        runs.append((run, name))
    plain = learning_curves(runs[:1], tmp_path / "plain.png", smooth=5)
    both = learning_curves(runs, tmp_path / "both.png", smooth=5)
    # 3 panels (13 in) without teach_* columns, 4 (17 in) with them, at 110 dpi
    assert mpimg.imread(plain).shape[1] == 13 * 110 and mpimg.imread(both).shape[1] == 17 * 110


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["protocol"].update(input_hash="0" * 16), "card contents"),
    (lambda d: d.update(split="val"), "splits"),
])
def test_rows_from_other_cards_splits_or_folders_are_refused(two_runs, tmp_path, edit, message):
    other = tmp_path / "other"
    shutil.copytree(two_runs / "exact", other)
    for s in other.rglob("summary.json"):
        d = json.loads(s.read_text())
        if "protocol" in d and "settings" in d:
            edit(d)
            s.write_text(json.dumps(d))
    with pytest.raises(ReportError, match=message):
        write_report([(two_runs / "exact", None), (other, "other")], tmp_path / "out", figures=False)


def test_rows_from_another_prepared_folder_are_refused(two_runs, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(two_runs / "exact", other)
    for r in other.rglob("run.json"):
        d = json.loads(r.read_text())
        d["config"]["data"] = "/somewhere/else"
        r.write_text(json.dumps(d))
    with pytest.raises(ReportError, match="data folders"):
        write_report([(two_runs / "exact", None), (other, "other")], tmp_path / "out", figures=False)


def test_compare_recovers_a_known_difference_and_finds_none_between_equals(tiny_synthetic, tmp_path):
    """Oracle with 1,000 correspondences against the same with 50 % of them replaced by outliers:
    the IR difference is -0.5 by construction and lies in the interval; a run against itself has an
    interval around 0."""
    from i2pbench.compare import compare

    data = tiny_synthetic[2].out
    for name, params in (("exact", {"count": 1000}), ("half", {"count": 1000, "outlier_ratio": 0.5})):
        evaluate(predict(data, "oracle", tmp_path / name, params=params, show_progress=False), show_progress=False)
    res = compare([tmp_path / "exact"], [tmp_path / "half"], boot=500)
    ir = res["metrics"]["ir"]
    assert ir["A"] > 0.95
    lo, hi = ir["ci95"]
    assert lo <= -0.5 + 0.02 and -0.5 - 0.02 <= hi and hi < 0      # contains the known -0.5, excludes 0
    same = compare([tmp_path / "exact"], [tmp_path / "exact"], boot=500)["metrics"]
    for m in same.values():
        assert m["ci95"][0] <= 0 <= m["ci95"][1] and m["delta"] == 0
    from typer.testing import CliRunner

    from i2pbench.cli import app

    out = CliRunner().invoke(app, ["compare", "--a", str(tmp_path / "exact"), "--b", str(tmp_path / "half"),
                                   "--boot", "200", "--out", str(tmp_path / "cmp.json")])
    assert out.exit_code == 0 and "IR" in out.output and (tmp_path / "cmp.json").is_file()


def test_seed_runs_give_mean_and_std_and_the_delta_table_recovers_a_known_difference(tiny_synthetic, tmp_path):
    """Two oracle 'methods' (30 % and 50 % outliers), two seeds each under one label: the tables
    print mean +- std, and table_delta.tex finds B - A = -20 IR points with an interval excluding 0;
    against itself the interval contains 0."""
    import re

    data = tiny_synthetic[2].out
    results = []
    for label, ratio in (("A", 0.3), ("B", 0.5)):
        for seed in (0, 1):
            run = predict(data, "oracle", tmp_path / f"{label}{seed}", params={"outlier_ratio": ratio, "seed": seed},
                          show_progress=False)
            evaluate(run, show_progress=False)
            results.append((tmp_path / f"{label}{seed}", label))
    written = write_report(results, tmp_path / "report", figures=False, delta_against="A", boot=500)
    t2 = (tmp_path / "report" / "table2_summary.tex").read_text()
    assert r"$\pm$" in t2 and "mean and standard deviation over runs" in t2
    delta = (tmp_path / "report" / "table_delta.tex").read_text()
    assert tmp_path / "report" / "table_delta.tex" in written
    ir = re.search(r"B & IR & \\textbf\{([-+\d.]+) \[([-+\d.]+), ([-+\d.]+)\]\}", delta)
    assert ir, delta
    d, lo, hi = map(float, ir.groups())
    assert abs(d + 20.0) < 1.0 and hi < 0
    same = write_report(results[:2] + [(p, "A again") for p, _ in results[:2]], tmp_path / "same", figures=False,
                        delta_against="A", boot=500)
    text = next(p for p in same if p.name == "table_delta.tex").read_text()
    m = re.search(r"A again & IR & ([-+\d.]+) \[([-+\d.]+), ([-+\d.]+)\]", text)
    assert m and float(m.group(2)) <= 0 <= float(m.group(3))
    with pytest.raises(ReportError, match="delta-against 'C'"):
        write_report(results, tmp_path / "bad", figures=False, delta_against="C")


def test_table9_weights_count_the_floating_values_of_the_checkpoint(tmp_path):
    import torch

    from i2pbench.report import _checkpoint_weights_m

    full = tmp_path / "full.pt"
    torch.save({"model": {"w": torch.zeros(3000), "b": torch.zeros(500, dtype=torch.float16),
                          "steps": torch.tensor(7)}, "config": {}}, full)
    bare = tmp_path / "bare.pt"
    torch.save({"w": torch.zeros(2000)}, bare)
    listed = tmp_path / "list.pt"
    torch.save([torch.zeros(5)], listed)
    assert _checkpoint_weights_m(str(full)) == 3500 / 1e6          # the integer counter is not a weight
    assert _checkpoint_weights_m(str(bare)) == 2000 / 1e6
    assert _checkpoint_weights_m(str(listed)) is None
    assert _checkpoint_weights_m(str(tmp_path / "absent.pt")) is None and _checkpoint_weights_m(None) is None


def test_table9_training_hours_add_up_the_chain_a_checkpoint_was_trained_by(tmp_path):
    import json

    from conftest import REPO

    from i2pbench.report import training_hours
    from i2pbench.zoo import load_zoo

    zoo = load_zoo(REPO / "checkpoints" / "zoo.toml")
    start = zoo["teacher-cpu-7scenes-mini-q5-11k"]
    assert training_hours(str(start.path)) == start.cpu_hours          # a zoo file: its recorded hours
    first, second = tmp_path / "first", tmp_path / "second"
    for run, times, init in ((first, [1800, 1800], str(start.path)), (second, [360, 720, 360], str(first / "model.pt"))):
        run.mkdir()
        (run / "model.pt").write_bytes(b"weights")
        (run / "train_log.csv").write_text("step,loss,time_s\n" + "".join(f"{i},1.0,{t}\n" for i, t in enumerate(times)))
        (run / "run.json").write_text(json.dumps({"config": {"init": init}}))
    assert abs(training_hours(str(first / "model.pt")) - (1.0 + start.cpu_hours)) < 1e-9
    assert abs(training_hours(str(second / "model.pt")) - (0.4 + 1.0 + start.cpu_hours)) < 1e-9
    (first / "run.json").write_text(json.dumps({"config": {"init": str(tmp_path / "elsewhere.pt")}}))
    assert training_hours(str(second / "model.pt")) is None            # a chain we cannot follow: no number
    assert training_hours(str(tmp_path / "absent.pt")) is None and training_hours(None) is None
    (first / "train_log.csv").write_text("step,loss,time_s\n0,1.0,1800\n1,1.0,1800\n2,1.0,1800\n3,1.0,90000\n")
    (first / "run.json").write_text(json.dumps({"config": {"init": None}}))
    assert abs(training_hours(str(first / "model.pt")) - 2.0) < 1e-9    # a stopped process's 25 h: one step


def test_published_rows_beside_a_one_scene_card_are_the_papers_kitchen_column(two_runs, tmp_path, monkeypatch):
    """The redkitchen-only cards get the seed paper's Table 1 Kitchen column, marked as published;
    a one-scene card shows them beside its mean over pairs (the same as its mean over scenes)."""
    from i2pbench import report

    kitchen = {name: vals for name, vals in report.REPORTED["7scenes-mini"]}
    assert report.REPORTED["7scenes-far"] == report.REPORTED["7scenes-mini"]
    assert kitchen["2D3D-MATR (reported, Kitchen)"] == {"ir": 52.5, "fmr": 95.9, "rr": 86.1}
    assert kitchen["FCGF-2D3D (reported, Kitchen)"]["rr"] == 79.0 and len(kitchen) == 6
    monkeypatch.setitem(report.REPORTED, "synthetic", report.REPORTED["7scenes-mini"])   # the tiny card: one room
    write_report([(two_runs / "exact", None)], tmp_path / "with", reported=True, figures=False)
    t2 = (tmp_path / "with" / "table2_summary.tex").read_text()
    assert "P2-Net (reported, Kitchen)" in t2 and "85.2" in t2
    write_report([(two_runs / "exact", None)], tmp_path / "without", figures=False)
    assert "reported" not in (tmp_path / "without" / "table2_summary.tex").read_text()


def test_a_checkpoint_recorded_in_another_clone_is_found_in_this_repository():
    """Committed results record the checkpoint path of the machine that evaluated them; a clean
    clone elsewhere must still read the zoo file's size, weights and training hours."""
    from conftest import REPO

    from i2pbench.report import _checkpoint_file

    name = "teacher-cpu-7scenes-mini-q5-lr.pt"
    here = REPO / "checkpoints" / name
    assert _checkpoint_file(f"/some/other/clone/checkpoints/{name}").resolve() == here.resolve()
    assert _checkpoint_file(f"checkpoints/{name}").resolve() == here.resolve()
    assert _checkpoint_file("/some/other/clone/checkpoints/absent.pt") is None
    assert _checkpoint_file(f"/some/other/clone/{name}") is None       # only a checkpoints/ path is mapped
