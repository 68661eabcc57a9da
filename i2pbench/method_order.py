"""A page's method order: one row per method family ranked by RR, beside the published order.

The seed paper ranks its families on 7-Scenes by RR (mean over scenes): TeaMatch 85.2 >
2D3D-MATR 75.8 > P2-Net 65.7 > FCGF-2D3D 61.4 > Predator-2D3D 48.5 (``report.REPORTED``). A page
that lists one row per family in its ``order`` key gets a section that ranks those rows by their
measured RR at occlusion 0 (ties broken by IR), sets each family's published RR and rank beside
it, counts the family pairs whose order agrees with the published one, and says for each step of
the measured order whether it is resolved: the paired RR difference between neighbours with its
bootstrap 95 % interval (:func:`i2pbench.compare.compare`), resolved where the interval excludes 0.
"""

from __future__ import annotations

from dataclasses import dataclass

from .compare import compare
from .entries import Entry, ReportError
from .report import REPORTED, delta_cell

# matcher name (a row's ``summary.json``) -> the family's name in the seed paper's tables
PUBLISHED_FAMILY = {"teacher": "2D3D-MATR", "teamatch": "TeaMatch", "fcgf-2d3d": "FCGF-2D3D",
                    "p2-net": "P2-Net", "predator-2d3d": "Predator-2D3D"}
# the seed paper's 7-Scenes RR (mean over scenes, %) per family
PUBLISHED_RR = {name.removesuffix(" (reported)"): vals["rr"] for name, vals in REPORTED["7scenes"]}


@dataclass(frozen=True)
class Ranked:
    """One row of the order: ``rr`` and ``ir`` are fractions (0-1) at occlusion 0;
    ``published_rr`` in %, None for a family the paper does not print."""

    row: str
    family: str
    rr: float
    ir: float
    published_rr: float | None


def _unoccluded(entries: dict[str, list[Entry]], row: str) -> list[Entry]:
    """The row's runs at occlusion 0 (one per training seed)."""
    return [e for e in entries[row] if e.occlusion == 0.0]


def rank_rows(entries: dict[str, list[Entry]], rows: list[str], where: str) -> list[Ranked]:
    """``rows`` (each the only row of its family) ranked by measured RR, then IR, best first; a
    row of several seeds by the mean over them.

    ``entries``: every page row's evaluated runs; ``where``: the page, for errors.

    Raises:
        ReportError: a row is not one of the page's, its matcher is no published family, or two
            rows share a family (the order is of families, not of models).
    """
    ranked, seen = [], {}
    for row in rows:
        runs = _unoccluded(entries, row) if row in entries else []
        if not runs:
            raise ReportError(f"{where}: order row {row!r} is not a row of the page with an occlusion-0 run")
        matcher = runs[0].summary["matcher"]["name"]
        family = PUBLISHED_FAMILY.get(matcher)
        if family is None:
            raise ReportError(f"{where}: order row {row!r} is matcher {matcher!r}, not one of the published "
                              f"families ({', '.join(sorted(PUBLISHED_FAMILY))})")
        if family in seen:
            raise ReportError(f"{where}: order rows {seen[family]!r} and {row!r} are both {family}; "
                              "list one row per family")
        seen[family] = row
        rr, ir = (sum(float(e.mean.get(k) or 0.0) for e in runs) / len(runs) for k in ("rr", "ir"))
        ranked.append(Ranked(row, family, rr, ir, PUBLISHED_RR.get(family)))
    return sorted(ranked, key=lambda r: (-r.rr, -r.ir))


def concordance(ranked: list[Ranked]) -> tuple[int, int, int]:
    """``(agree, disagree, tied)`` over the pairs of published families: a pair agrees when the
    measured RR orders it as the published RR does, is tied when the measured RR is equal."""
    pub = [r for r in ranked if r.published_rr is not None]
    agree = disagree = tied = 0
    for i, a in enumerate(pub):
        for b in pub[i + 1:]:
            measured, published = a.rr - b.rr, a.published_rr - b.published_rr
            if measured == 0:
                tied += 1
            elif (measured > 0) == (published > 0):
                agree += 1
            else:
                disagree += 1
    return agree, disagree, tied


def order_section(entries: dict[str, list[Entry]], rows: list[str], where: str, boot: int = 2000) -> list[str]:
    """The page section (Markdown lines) for the ``order`` rows: the ranked table, the published
    order, the agreeing family pairs and each neighbouring step's paired RR difference."""
    ranked = rank_rows(entries, rows, where)
    published = sorted((r for r in ranked if r.published_rr is not None), key=lambda r: -r.published_rr)
    pub_rank = {r.family: i + 1 for i, r in enumerate(published)}
    lines = ["", "## The method order (RR, no occlusion)", "",
             "Each family's row ranked by its RR here (ties by IR), beside the seed paper's 7-Scenes RR "
             "(mean over scenes; paper-scale models on the official split, not measured here) and the "
             "rank it gives the same families.", "",
             "| rank | row | family | RR | IR | published RR | published rank |", "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(ranked):
        lines.append(f"| {i + 1} | `{r.row}` | {r.family} | {100 * r.rr:.1f} | {100 * r.ir:.1f} | "
                     + ("-- | --" if r.published_rr is None else f"{r.published_rr:.1f} | {pub_rank[r.family]}")
                     + " |")
    agree, disagree, tied = concordance(ranked)
    total = agree + disagree + tied
    lines += ["", "Measured: " + " > ".join(f"{r.family} {100 * r.rr:.1f}" for r in ranked) + ". "
              "Published: " + " > ".join(f"{r.family} {r.published_rr:.1f}" for r in published) + ". "
              f"Family pairs in the published order: {agree} of {total}"
              + (f" ({tied} tied)" if tied else "") + ".", ""]
    steps = []
    for hi, lo in zip(ranked, ranked[1:]):
        res = compare([e.eval_dir for e in _unoccluded(entries, lo.row)],
                      [e.eval_dir for e in _unoccluded(entries, hi.row)], boot=boot, labels=(lo.row, hi.row))
        text, resolved = delta_cell(res, "rr")
        steps.append(f"{hi.family} - {lo.family} {'**' + text + '**' if resolved else text}")
    if steps:
        lines += ["Each step of the measured order, RR points paired over pairs (bootstrap 95 % interval; bold: "
                  "resolved, the interval excludes 0): " + "; ".join(steps) + "."]
    return lines
