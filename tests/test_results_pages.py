"""The committed pages are what `i2pbench results build` makes from the committed results, and
`results add` / `results build` work on a fresh run."""

import json
import shutil

import pytest
from conftest import REPO
from typer.testing import CliRunner

from i2pbench.cli import app
from i2pbench.results import README_END, README_START, build_pages

runner = CliRunner()


def test_committed_pages_and_readme_table_equal_a_rebuild(tmp_path, monkeypatch):
    """Every LaTeX table and page under reports/<card>/ and the README's results block, rebuilt from
    results/ (figures are drawn by matplotlib, whose bytes vary by version: they are not compared)."""
    monkeypatch.chdir(REPO)          # rows name their checkpoints relative to the repository
    readme = tmp_path / "README.md"
    shutil.copy(REPO / "README.md", readme)
    build_pages(REPO / "results", tmp_path / "reports", figures=False, readme=readme)
    cards = sorted(p.name for p in (REPO / "results").iterdir() if p.is_dir())
    assert cards and cards == sorted(p.name for p in (tmp_path / "reports").iterdir() if p.is_dir())
    assert (tmp_path / "reports" / "README.md").read_text() == (REPO / "reports" / "README.md").read_text()
    for card in cards:
        made = sorted(p.name for p in (tmp_path / "reports" / card).iterdir())
        committed = sorted(p.name for p in (REPO / "reports" / card).iterdir() if p.suffix in (".tex", ".md"))
        assert made == committed, card
        for name in made:
            assert (tmp_path / "reports" / card / name).read_text() == (REPO / "reports" / card / name).read_text(), \
                f"reports/{card}/{name} differs from a rebuild: run `i2pbench results build`"
    assert readme.read_text() == (REPO / "README.md").read_text(), "README results block: run `i2pbench results build`"
    block = readme.read_text().split(README_START)[1].split(README_END)[0]
    assert block.count("\n|") >= 3


def test_add_and_build_a_page_from_a_fresh_run(tiny_synthetic, tmp_path):
    data = str(tiny_synthetic[2].out)
    for name, ratio in (("clean", "0"), ("noisy", "0.6")):
        assert runner.invoke(app, ["eval", "--matcher", "oracle", "--param", f"outlier_ratio={ratio}", "--data", data,
                                   "--out", str(tmp_path / name), "--occlusion", "0.3"]).exit_code == 0
        res = runner.invoke(app, ["results", "add", "--run", str(tmp_path / name), "--name", f"oracle-{name}",
                                  "--root", str(tmp_path / "results")])
        assert res.exit_code == 0, res.output
    row = tmp_path / "results" / "synthetic" / "oracle-clean" / "occlusion-0.30"
    assert (row / "run.json").is_file() and not (row / "predictions").exists()
    refused = runner.invoke(app, ["results", "add", "--run", str(tmp_path / "clean"), "--name", "oracle-clean",
                                  "--root", str(tmp_path / "results")])
    assert refused.exit_code == 2 and "--overwrite" in refused.output
    (tmp_path / "results" / "synthetic" / "page.toml").write_text(
        'title = "tiny"\nrows = ["oracle-noisy", "oracle-clean"]\nheadline = ["oracle-clean"]\n'
        'delta_against = "oracle-clean"\n'
        '[[compare]]\nagainst = "oracle-clean"\nrows = ["oracle-noisy"]\nnote = "noise against none"\n')
    res = runner.invoke(app, ["results", "build", "--root", str(tmp_path / "results"), "--out",
                              str(tmp_path / "reports"), "--no-figures", "--readme", str(tmp_path / "none.md")])
    assert res.exit_code == 0, res.output
    page = (tmp_path / "reports" / "synthetic" / "README.md").read_text()
    assert page.index("`oracle-noisy`") < page.index("`oracle-clean`") and "under occlusion" in page
    assert (tmp_path / "reports" / "synthetic" / "table_delta.tex").is_file()
    # the [[compare]] section: noisy minus clean, one line per metric and the RR ratio, equal to `compare`
    section = page.split("## Paired differences to `oracle-clean`")[1].split("## Figures")[0]
    assert "noise against none" in section and section.count("`oracle-noisy`") == 3
    cli = runner.invoke(app, ["compare", "--a", str(row), "--b", str(row.parent.parent / "oracle-noisy" / row.name),
                              "--out", str(tmp_path / "cmp.json")])
    assert cli.exit_code == 0, cli.output
    ir = json.loads((tmp_path / "cmp.json").read_text())["metrics"]["ir"]
    ir_line = next(line for line in section.splitlines() if "IR (points)" in line)
    assert f"{100 * ir['delta']:+.1f} [{100 * ir['ci95'][0]:+.1f}, {100 * ir['ci95'][1]:+.1f}]" in ir_line
    assert (tmp_path / "reports" / "synthetic" / "table_delta_oracle_clean.tex").is_file()
    (tmp_path / "results" / "synthetic" / "page.toml").write_text(
        'rows = ["oracle-noisy", "oracle-clean"]\n[[compare]]\nagainst = "oracle-clean"\nrows = ["oracle-x"]\n')
    bad = runner.invoke(app, ["results", "build", "--root", str(tmp_path / "results"), "--out", str(tmp_path / "r3")])
    assert bad.exit_code == 2 and "oracle-x not among the page's rows" in bad.output
    (tmp_path / "results" / "synthetic" / "page.toml").write_text('rows = ["oracle-gone"]\n')
    bad = runner.invoke(app, ["results", "build", "--root", str(tmp_path / "results"), "--out", str(tmp_path / "r2")])
    assert bad.exit_code == 2 and "rows without results: oracle-gone" in bad.output


@pytest.mark.parametrize("text", ["no markers here\n"])
def test_a_readme_without_the_block_is_refused(tmp_path, text):
    from i2pbench.report import ReportError
    from i2pbench.results import update_readme

    (tmp_path / "R.md").write_text(text)
    with pytest.raises(ReportError, match="no generated results block"):
        update_readme(tmp_path / "R.md", [])


def test_results_eval_makes_a_pages_rows_from_the_zoo_and_keeps_rows_that_have_results(tiny_synthetic, tmp_path):
    """`i2pbench results eval CARD`: every row of the page evaluated with its zoo matcher on the
    page's data, copied into results/; a second call keeps them; bad pages are refused before any
    prediction."""
    from conftest import REPO

    from i2pbench.report import ReportError
    from i2pbench.results import evaluate_page
    from i2pbench.zoo import load_zoo

    name = "teacher-cpu-synthetic-train-32k-lr"
    zoo = {name: load_zoo(REPO / "checkpoints" / "zoo.toml")[name]}
    card = tmp_path / "results" / "synthetic"
    card.mkdir(parents=True)
    data = tiny_synthetic[2].out
    page = f'rows = ["{name}"]\ndata = "{data}"\nocclusion = []\n'   # level 0 only: one forward per pair
    (card / "page.toml").write_text(page)
    runs = tmp_path / "runs"
    assert evaluate_page(card, runs, zoo=zoo, say=lambda m: None) == [name]
    levels = sorted(p.name for p in (card / name).iterdir())
    assert levels == ["occlusion-0.00"]
    assert sorted(p.name for p in (runs / "synthetic" / name).iterdir()) == levels
    assert evaluate_page(card, runs, zoo=zoo, say=lambda m: None) == []            # kept
    assert evaluate_page(card, runs, only=[name], zoo=zoo, say=lambda m: None) == [name]  # named: redone
    build_pages(card.parent, tmp_path / "reports", figures=False)
    assert f"`{name}`" in (tmp_path / "reports" / "synthetic" / "README.md").read_text()

    def refused(text, match, **kw):
        (card / "page.toml").write_text(text)
        with pytest.raises(ReportError, match=match):
            evaluate_page(card, tmp_path / "runs-refused", zoo=zoo, say=lambda m: None, **kw)
        assert not (tmp_path / "runs-refused").exists()

    refused(f'rows = ["nobody", "{name}"]\ndata = "{data}"\n', "not zoo models")
    refused(f'rows = ["{name}"]\n', "no `data`")
    refused(f'rows = ["{name}"]\ndata = "{tmp_path}"\n', "not a prepared folder")
    refused(f'rows = ["{name}"]\ndata = "{data}"\noccluson = [0.2]\n', "unknown key")
    refused(page, "not among its rows", only=["other"])
    refused(page.replace("[]", "[1.5]"), "must lie in")
    (tmp_path / "results" / "7scenes-mini").mkdir()
    (tmp_path / "results" / "7scenes-mini" / "page.toml").write_text(page)
    with pytest.raises(ReportError, match="prepared with card 'synthetic'"):
        evaluate_page(tmp_path / "results" / "7scenes-mini", tmp_path / "runs-refused", zoo=zoo, say=lambda m: None)
