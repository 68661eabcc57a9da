"""``report``: evaluation summaries -> booktabs LaTeX tables (the paper's layouts) and figures.

Tables: per-scene IR/FMR/RR (Table 1 style), dataset summary PIR/IR/FMR/RR (Table 2), method
comparison IR/FMR/RR/RRE/RTE (Table 3), IR under occlusion (Table 7) and efficiency RR / time per
pair / model size / peak memory (Table 9). The best value of each column is bold; oracle rows are
marked with a dagger and never bold, rows whose matcher was given the query depth with a double
dagger; published numbers may be added as "(reported)" rows. Rows from
different protocol versions are refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .files import atomic_write_text

# published reference rows (mean over scenes, %), PROTOCOL.md and the TeaMatch paper; shown only beside
# entries whose headline is the mean over scenes
REPORTED = {
    "7scenes": [("2D3D-MATR (reported)", {"ir": 50.1, "fmr": 92.1, "rr": 75.8}),
                ("TeaMatch (reported)", {"ir": 54.6, "fmr": 92.9, "rr": 85.2, "pir": 86.9})],
    "rgbdv2": [("2D3D-MATR (reported)", {"ir": 32.4, "fmr": 90.8, "rr": 56.4})],
}


class ReportError(Exception):
    pass


@dataclass
class Entry:
    """One evaluated run: a method at one occlusion level."""

    label: str
    summary: dict
    eval_dir: Path

    @property
    def occlusion(self) -> float:
        return float(self.summary["occlusion"])

    @property
    def oracle(self) -> bool:
        return bool(self.summary.get("oracle"))

    @property
    def query_depth(self) -> bool:
        """The matcher was given the query depth (run.json; a run written before the field: False)."""
        try:
            return bool(json.loads((self.eval_dir.parent / "run.json").read_text()).get("query_depth"))
        except (OSError, ValueError):
            return False

    @property
    def aggregate(self) -> str:
        """The card's headline mean (``evaluation.aggregate``; summaries before it: over scenes)."""
        return self.summary.get("aggregate", "mean-over-scenes")

    @property
    def mean(self) -> dict:
        """The headline means of the metrics (fractions; RRE degrees, RTE metres)."""
        return self.summary.get("mean") or self.summary["mean_over_scenes"]


def _method_label(s: dict) -> str:
    m = s["matcher"]
    params = {k: v for k, v in m["params"].items() if k not in ("checkpoint",)}
    extra = ", ".join(f"{k}={v}" for k, v in sorted(params.items()))
    return m["name"] + (f" ({extra})" if extra else "")


def find_entries(path: Path, label: str | None = None) -> list[Entry]:
    """Eval folders under ``path``: an eval folder itself, a run folder (its newest eval) or an
    ``i2pbench eval --out`` folder (each occlusion level's run)."""
    path = Path(path)
    if (path / "summary.json").is_file() and (path / "eval.json").is_file():
        evals = [path]
    elif (path / "run.json").is_file():
        found = sorted(path.glob("eval-*/summary.json"), key=lambda p: p.stat().st_mtime)
        evals = [found[-1].parent] if found else []
    else:
        evals = []
        for run in sorted(path.glob("occlusion-*")):
            evals += [e.eval_dir for e in find_entries(run)]
    if not evals:
        raise ReportError(f"{path}: no evaluation found (run `i2pbench eval` or `i2pbench evaluate` first)")
    out = []
    for e in evals:
        s = json.loads((e / "summary.json").read_text())
        out.append(Entry(label or _method_label(s), s, e))
    return out


def _run_data(e: Entry) -> str | None:
    """The prepared folder an entry's predictions were made on (its run.json)."""
    try:
        return json.loads((e.eval_dir.parent / "run.json").read_text())["config"]["data"]
    except (OSError, ValueError, KeyError):
        return None


def check_protocols(entries: list[Entry]) -> dict:
    """Rows may stand side by side only when they measured the same thing: one protocol and
    version, one card content (input hash), one split and one prepared folder."""
    protos = {(e.summary["protocol"]["name"], e.summary["protocol"]["version"]) for e in entries}
    if len(protos) > 1:
        raise ReportError("refusing to put rows from different protocols side by side: "
                          + ", ".join(f"{n} v{v}" for n, v in sorted(protos)))
    for what, value in (("card contents (input hash)", lambda e: e.summary["protocol"].get("input_hash")),
                        ("splits", lambda e: e.summary.get("split")),
                        ("headline means (evaluation.aggregate)", lambda e: e.aggregate), ("data folders", _run_data)):
        seen: dict = {}
        for e in entries:
            seen.setdefault(value(e), []).append(e)
        if len(seen) > 1:
            listed = "; ".join(f"{k}: {', '.join(str(x.eval_dir) for x in v[:2])}" for k, v in seen.items())
            raise ReportError(f"refusing to put rows with different {what} side by side ({listed})")
    return entries[0].summary["protocol"]


def _fmt(v, digits=1) -> str:
    return "--" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.{digits}f}"


def _table(caption: str, label: str, header: list[str], rows: list[tuple[str, list, bool]],
           better: list[str], digits: list[int], note: str = "") -> str:
    """Booktabs table; ``better`` per column: 'max', 'min' or '' (no bold)."""
    best = []
    for c, rule in enumerate(better):
        vals = [r[1][c] for r in rows if not r[2] and r[1][c] is not None and not np.isnan(r[1][c])]
        best.append((max(vals) if rule == "max" else min(vals)) if vals and rule else None)
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{caption}}}", rf"\label{{{label}}}",
             r"\begin{tabular}{l" + "c" * len(header) + "}", r"\toprule",
             "Method & " + " & ".join(header) + r" \\", r"\midrule"]
    for name, vals, excluded in rows:
        cells = []
        for c, v in enumerate(vals):
            text = _fmt(v, digits[c])
            if best[c] is not None and v is not None and not excluded and round(v, digits[c]) == round(best[c], digits[c]):
                text = rf"\textbf{{{text}}}"
            cells.append(text)
        lines.append(name + " & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    if note:
        lines.append(rf"\par\smallskip{{\footnotesize {note}}}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def _tex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("%", r"\%"), ("&", r"\&"), ("#", r"\#"),
                 ("{", r"\{"), ("}", r"\}")):
        text = text.replace(a, b)
    return text


def _row_name(e: Entry) -> str:
    return _tex_escape(e.label) + (r" $\dagger$" if e.oracle else "") + (r" $\ddagger$" if e.query_depth else "")


def _pct(v):
    return None if v is None else 100.0 * v


def write_report(results: list[tuple[Path, str | None]], out: str | Path, reported: bool = False,
                 figures: bool = True) -> list[Path]:
    """Write the tables (and figures) for the given result folders. Returns the written paths."""
    out = Path(out)
    entries = [e for path, label in results for e in find_entries(path, label)]
    proto = check_protocols(entries)
    methods = list(dict.fromkeys(e.label for e in entries))
    base = {m: next((e for e in entries if e.label == m and e.occlusion == 0), None) for m in methods}
    base = {m: e for m, e in base.items() if e is not None}
    dagger = " ".join(
        ([r"$\dagger$: oracle (reads the ground truth)."] if any(e.oracle for e in entries) else [])
        + ([r"$\ddagger$: given the query depth (masks image patches without depth, as the reference does)."]
           if any(e.query_depth for e in entries) else []))
    written = []
    proto_txt = f"protocol {proto['name']} v{proto['version']}"
    # published rows are means over scenes: beside a mean-over-pairs headline they would mislead
    rep = REPORTED.get(proto["name"], []) if reported and entries[0].aggregate == "mean-over-scenes" else []

    def save(name: str, text: str):
        path = out / name
        atomic_write_text(path, text)
        written.append(path)

    # Table 1: per scene IR / FMR / RR
    scenes = sorted({s for e in base.values() for s in e.summary.get("per_scene", {})})
    header, rows = [], []
    for m, e in base.items():
        header += [f"{_tex_escape(m)} IR", "FMR", "RR"]
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{Per-scene results (\%), {_tex_escape(proto_txt)}.}}",
             r"\label{tab:per-scene}", r"\begin{tabular}{l" + "ccc" * len(base) + "}", r"\toprule",
             "Scene & " + " & ".join(rf"\multicolumn{{3}}{{c}}{{{_row_name(e)}}}" for e in base.values())
             + r" \\", " & " + " & ".join(["IR & FMR & RR"] * len(base)) + r" \\", r"\midrule"]
    mean_row = "Mean" if entries[0].aggregate == "mean-over-scenes" else "Mean over pairs"
    for scene in scenes + [mean_row]:
        cells = []
        for e in base.values():
            v = e.mean if scene == mean_row else e.summary["per_scene"].get(scene)
            cells += [_fmt(_pct(v[k])) if v else "--" for k in ("ir", "fmr", "rr")]
        if scene == mean_row:
            lines.append(r"\midrule")
        lines.append(_tex_escape(scene) + " & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"] + ([rf"\par\smallskip{{\footnotesize {dagger}}}"] if dagger else [])
    lines.append(r"\end{table}")
    save("table1_per_scene.tex", "\n".join(lines) + "\n")

    def mos(e, k):
        return e.mean.get(k)

    # Table 2: PIR / IR / FMR / RR
    rows = [(_tex_escape(name), [vals.get(k) for k in ("pir", "ir", "fmr", "rr")], True) for name, vals in rep]
    rows += [(_row_name(e), [_pct(mos(e, k)) for k in ("pir", "ir", "fmr", "rr")], e.oracle) for e in base.values()]
    save("table2_summary.tex", _table(f"Dataset summary (\\%, {entries[0].aggregate.replace('-', ' ')}), {_tex_escape(proto_txt)}.",
                                      "tab:summary", ["PIR", "IR", "FMR", "RR"], rows, ["max"] * 4, [1] * 4,
                                      dagger))
    # Table 3: comparison with pose errors
    rows = [(_tex_escape(name), [vals.get(k) for k in ("ir", "fmr", "rr")] + [None, None], True) for name, vals in rep]
    rows += [(_row_name(e), [_pct(mos(e, "ir")), _pct(mos(e, "fmr")), _pct(mos(e, "rr")), mos(e, "rre_deg"),
                             None if mos(e, "rte_m") is None else 100 * mos(e, "rte_m")], e.oracle)
             for e in base.values()]
    save("table3_comparison.tex", _table(f"Method comparison, {_tex_escape(proto_txt)}. RRE in degrees and RTE in cm "
                                         "over registered pairs.", "tab:comparison",
                                         ["IR (\\%)", "FMR (\\%)", "RR (\\%)", "RRE", "RTE"], rows,
                                         ["max", "max", "max", "min", "min"], [1, 1, 1, 2, 2], dagger))
    # Table 7: IR under occlusion
    levels = sorted({e.occlusion for e in entries})
    rows = []
    for m in methods:
        by_level = {e.occlusion: e for e in entries if e.label == m}
        any_e = next(iter(by_level.values()))
        rows.append((_row_name(any_e), [_pct(by_level[lv].mean["ir"]) if lv in by_level else None
                                        for lv in levels], any_e.oracle))
    save("table7_occlusion.tex", _table(f"Inlier ratio (\\%) under occlusion, {_tex_escape(proto_txt)}.",
                                        "tab:occlusion", [f"{lv:g}" for lv in levels], rows, ["max"] * len(levels),
                                        [1] * len(levels), dagger))
    # Table 9: efficiency
    rows = []
    for e in base.values():
        ckpt = e.summary["matcher"].get("checkpoint")
        size = Path(ckpt).stat().st_size / 2**20 if ckpt and Path(ckpt).is_file() else None
        t = e.summary.get("matcher_time_s_median")
        rows.append((_row_name(e), [_pct(mos(e, "rr")), None if t is None else 1000 * t, size,
                                    e.summary.get("peak_mem_mb_max")], e.oracle))
    save("table9_efficiency.tex", _table(f"Efficiency, {_tex_escape(proto_txt)}: RR (\\%), median matcher time per "
                                         "pair (ms), model size (MB), peak memory (MB; CUDA peak on GPU, traced "
                                         "Python/numpy heap on CPU).", "tab:efficiency",
                                         ["RR", "Time", "Size", "Memory"], rows, ["max", "min", "min", "min"],
                                         [1, 1, 1, 1], dagger))
    if figures:
        from .report_figures import correspondence_view, error_cdfs, occlusion_curves

        written.append(occlusion_curves(entries, out / "occlusion.png"))
        written.append(error_cdfs(list(base.values()), out / "rre_rte_cdf.png"))
        for e in base.values():
            written.append(correspondence_view(e, out / f"correspondences_{_slug(e.label)}.png"))
    return written


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")[:60]
