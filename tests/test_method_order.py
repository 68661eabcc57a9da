"""A page's method order: rows ranked by RR, the published order beside, the agreeing family pairs."""

from pathlib import Path

import pytest
from conftest import REPO

from i2pbench.entries import Entry, ReportError, find_entries
from i2pbench.method_order import concordance, order_section, rank_rows
from i2pbench.results import _page


def _entry(matcher: str, rr: float, ir: float, occlusion: float = 0.0) -> Entry:
    return Entry(matcher, {"matcher": {"name": matcher}, "mean": {"rr": rr, "ir": ir}, "occlusion": occlusion},
                 Path("unused"))


def test_rank_and_concordance_against_the_published_order():
    # published: 2D3D-MATR 75.8 > P2-Net 65.7 > FCGF-2D3D 61.4 > Predator-2D3D 48.5
    entries = {"t": [_entry("teacher", 0.5, 0.3), _entry("teacher", 0.1, 0.1, occlusion=0.4)],
               "f": [_entry("fcgf-2d3d", 0.6, 0.2)],
               "p": [_entry("p2-net", 0.3, 0.25)],
               "d": [_entry("predator-2d3d", 0.3, 0.1)]}
    ranked = rank_rows(entries, ["t", "f", "p", "d"], "page")
    assert [r.row for r in ranked] == ["f", "t", "p", "d"]          # the RR tie of p and d broken by IR
    assert [r.published_rr for r in ranked] == [61.4, 75.8, 65.7, 48.5]
    # agree: f>d, t>p, t>d; disagree: f>t, f>p; tied: p=d
    assert concordance(ranked) == (3, 2, 1)


def test_a_row_of_several_seeds_ranks_by_their_mean():
    entries = {"t": [_entry("teacher", 0.2, 0.3), _entry("teacher", 0.6, 0.3)], "f": [_entry("fcgf-2d3d", 0.5, 0.2)]}
    ranked = rank_rows(entries, ["f", "t"], "page")
    assert [r.row for r in ranked] == ["f", "t"] and ranked[1].rr == pytest.approx(0.4)


@pytest.mark.parametrize("rows, entries, message", [
    (["t", "u"], {"t": [_entry("teacher", 0.5, 0.3)], "u": [_entry("teacher", 0.4, 0.3)]}, "both 2D3D-MATR"),
    (["o"], {"o": [_entry("oracle", 1.0, 1.0)]}, "not one of the published families"),
    (["x"], {"t": [_entry("teacher", 0.5, 0.3)]}, "'x' is not a row of the page"),
    (["t"], {"t": [_entry("teacher", 0.5, 0.3, occlusion=0.2)]}, "occlusion-0 run"),
])
def test_bad_order_rows_are_refused_naming_the_page(rows, entries, message):
    with pytest.raises(ReportError, match=message) as exc:
        rank_rows(entries, rows, "results/x/page.toml")
    assert "results/x/page.toml" in str(exc.value)


def test_a_page_refuses_order_rows_that_are_not_its_rows(tmp_path):
    card = tmp_path / "card"
    for row in ("a", "b"):
        (card / row).mkdir(parents=True)
    (card / "page.toml").write_text('rows = ["a", "b"]\norder = ["a", "c"]\n')
    with pytest.raises(ReportError, match=r"page.toml: order rows c not among"):
        _page(card)
    (card / "page.toml").write_text('rows = ["a", "b"]\norder = "a"\n')
    with pytest.raises(ReportError, match="must be a list of row names"):
        _page(card)


def test_the_section_from_committed_7scenes_mini_results():
    """The five families at the from-scratch teacher's budget: the ranked table, both orders and
    each step's paired RR difference, resolved (bold) only where its interval excludes 0."""
    root = REPO / "results" / "7scenes-mini"
    rows = ["teacher-cpu-7scenes-mini-scratch-s1", "fcgf-2d3d-cpu-7scenes-mini", "p2-net-cpu-7scenes-mini",
            "predator-2d3d-cpu-7scenes-mini"]
    entries = {r: find_entries(root / r, r) for r in rows}
    text = "\n".join(order_section(entries, rows, "results/7scenes-mini/page.toml", boot=500))
    assert "Published: 2D3D-MATR 75.8 > P2-Net 65.7 > FCGF-2D3D 61.4 > Predator-2D3D 48.5." in text
    ranked = rank_rows(entries, rows, "page")
    assert text.count("\n| ") == 1 + len(rows)                     # header and one line per family
    for a, b in zip(ranked, ranked[1:]):
        assert a.rr >= b.rr
        assert f"{a.family} - {b.family} " in text
    assert "P2-Net - Predator-2D3D **+" in text                    # resolved over 38 pairs
    assert "FCGF-2D3D - 2D3D-MATR +" in text                       # not resolved: no bold
