"""``report``: evaluation summaries -> booktabs LaTeX tables (the paper's layouts) and figures.

Tables: per-scene IR/FMR/RR (Table 1 style), dataset summary PIR/IR/FMR/RR (Table 2), method
comparison IR/FMR/RR/RRE/RTE (Table 3), IR under occlusion (Table 7) and efficiency RR / time per
pair / model size / peak memory (Table 9). The best value of each column is bold; oracle rows are
marked with a dagger and never bold, rows whose matcher was given the query depth with a double
dagger; published numbers may be added as "(reported)" rows. Rows from
different protocol versions are refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .compare import compare
from .entries import Entry, ReportError, check_protocols, find_entries, parse_evaluation, run_evaluation  # noqa: F401 (re-exported)
from .files import atomic_write_text

# published reference rows (mean over scenes, %), docs/protocol.md and the TeaMatch paper; shown only beside
# entries whose headline is the mean over scenes
# (the baselines' and Diff2I2P's rows: the TeaMatch paper's Tables 1 and 2, which take them from the
# 2D3D-MATR paper and Diff2I2P's)
REPORTED = {
    "7scenes": [("FCGF-2D3D (reported)", {"ir": 22.8, "fmr": 78.8, "rr": 61.4}),
                ("P2-Net (reported)", {"ir": 31.7, "fmr": 79.0, "rr": 65.7}),
                ("Predator-2D3D (reported)", {"ir": 23.4, "fmr": 77.5, "rr": 48.5}),
                ("2D3D-MATR (reported)", {"ir": 50.1, "fmr": 92.1, "rr": 75.8}),
                ("Diff2I2P (reported)", {"ir": 53.2, "fmr": 92.2, "rr": 83.0}),
                ("TeaMatch (reported)", {"ir": 54.6, "fmr": 92.9, "rr": 85.2, "pir": 86.9})],
    "rgbdv2": [("FCGF-2D3D (reported)", {"pir": 20.1, "ir": 10.3, "fmr": 29.2, "rr": 32.5}),
               ("P2-Net (reported)", {"pir": 30.4, "ir": 14.5, "fmr": 63.7, "rr": 41.7}),
               ("Predator-2D3D (reported)", {"pir": 32.6, "ir": 15.8, "fmr": 68.1, "rr": 33.6}),
               ("2D3D-MATR (reported)", {"ir": 32.4, "fmr": 90.8, "rr": 56.4}),
               ("Diff2I2P (reported)", {"pir": 60.8, "ir": 36.9, "fmr": 77.1, "rr": 60.5}),
               ("TeaMatch (reported)", {"pir": 61.3, "ir": 37.6, "fmr": 78.3, "rr": 63.1})],
}
# the Kitchen column of the same 7-Scenes table (IR, FMR, RR on the official redkitchen test sequences
# 3, 4, 6, 12, 14): the nearest published figures for the cards drawn from redkitchen frames alone, whose
# own test views are other frames of that kitchen
_KITCHEN = [("FCGF-2D3D", 22.5, 87.7, 79.0), ("P2-Net", 32.8, 92.2, 85.2), ("Predator-2D3D", 22.2, 80.6, 62.6),
            ("2D3D-MATR", 52.5, 95.9, 86.1), ("Diff2I2P", 54.2, 96.2, 90.2), ("TeaMatch", 55.1, 96.7, 92.2)]
for _card in ("7scenes-mini", "7scenes-mini-q5", "7scenes-far", "7scenes-far-q5"):
    REPORTED[_card] = [(f"{m} (reported, Kitchen)", {"ir": ir, "fmr": fmr, "rr": rr}) for m, ir, fmr, rr in _KITCHEN]


def _centre(v):
    """The value a cell is ranked by: the mean of a (mean, std) cell."""
    return v[0] if isinstance(v, tuple) else v


def _fmt(v, digits=1) -> str:
    """A cell: a number, "mean +- std" in LaTeX for a (mean, std) pair (several seeds), or -- when missing."""
    if isinstance(v, tuple):
        return f"{_fmt(v[0], digits)} $\\pm$ {_fmt(v[1], digits)}"
    return "--" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.{digits}f}"


def seed_cell(values: list):
    """One table cell from the runs (training seeds) of one method: the value itself for one run,
    (mean, std over runs) for several (population std, as ``compare``'s ``seed_std``); None
    when any run lacks the value."""
    if not values or any(v is None or (isinstance(v, float) and np.isnan(v)) for v in values):
        return None
    return float(values[0]) if len(values) == 1 else (float(np.mean(values)), float(np.std(values)))


def _table(caption: str, label: str, header: list[str], rows: list[tuple[str, list, bool]],
           better: list[str], digits: list[int], note: str = "") -> str:
    """Booktabs table; ``better`` per column: 'max', 'min' or '' (no bold). Cells are numbers or
    (mean, std) pairs, ranked by the mean."""
    best = []
    for c, rule in enumerate(better):
        vals = [_centre(r[1][c]) for r in rows if not r[2] and r[1][c] is not None and not np.isnan(_centre(r[1][c]))]
        best.append((max(vals) if rule == "max" else min(vals)) if vals and rule else None)
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{caption}}}", rf"\label{{{label}}}",
             r"\begin{tabular}{l" + "c" * len(header) + "}", r"\toprule",
             "Method & " + " & ".join(header) + r" \\", r"\midrule"]
    for name, vals, excluded in rows:
        cells = []
        for c, v in enumerate(vals):
            text = _fmt(v, digits[c])
            if best[c] is not None and v is not None and not excluded and \
                    round(_centre(v), digits[c]) == round(best[c], digits[c]):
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
                 figures: bool = True, delta_against: str | None = None, boot: int = 2000,
                 evaluation: dict[str, str] | None = None, correspondences: bool = True) -> list[Path]:
    """Write the tables (and figures) for the given result folders. Returns the written paths.

    Folders given the same label are runs of one method (training seeds, for example): every
    cell is then their mean $\\pm$ std. ``delta_against`` names the label every other method is
    compared with (:func:`i2pbench.compare.compare`: paired differences over pairs with bootstrap
    95 % intervals, seeds resampled too) in ``table_delta.tex``. ``evaluation`` picks the evaluation
    of run folders that hold several (see :func:`run_evaluation`). ``correspondences`` draws each
    method's matches on its first pair (it reads the predictions and the image, so committed
    results without them pass False).
    """
    out = Path(out)
    entries = [e for path, label in results for e in find_entries(path, label, evaluation)]
    proto = check_protocols(entries)
    methods = list(dict.fromkeys(e.label for e in entries))
    runs: dict[tuple[str, float], list[Entry]] = {}
    for e in entries:
        runs.setdefault((e.label, e.occlusion), []).append(e)
    base = {m: runs[(m, 0.0)] for m in methods if (m, 0.0) in runs}   # method -> its runs at occlusion 0
    if delta_against is not None and delta_against not in methods:
        raise ReportError(f"--delta-against {delta_against!r}: no results with that label (labels: {', '.join(methods)})")
    dagger = " ".join(
        ([r"$\dagger$: oracle (reads the ground truth)."] if any(e.oracle for e in entries) else [])
        + ([r"$\ddagger$: given the query depth (masks image patches without depth, as the reference does)."]
           if any(e.query_depth for e in entries) else [])
        + ([r"$\pm$: mean and standard deviation over runs with the same label (seeds)."]
           if any(len(v) > 1 for v in runs.values()) else []))
    written = []
    proto_txt = protocol_caption(proto)
    # published rows are means over scenes: beside a mean-over-pairs headline they would mislead, unless
    # the card has one scene (then both means are the same)
    one_scene = len({s for e in entries for s in e.summary.get("per_scene", {})}) == 1
    rep = REPORTED.get(proto["name"], []) if reported and (entries[0].aggregate == "mean-over-scenes"
                                                           or one_scene) else []

    def save(name: str, text: str):
        path = out / name
        atomic_write_text(path, text)
        written.append(path)

    def cell(es: list[Entry], get, scale: float = 100.0):
        v = seed_cell([get(e) for e in es])
        if v is None:
            return None
        return tuple(scale * x for x in v) if isinstance(v, tuple) else scale * v

    def mos(es, k, scale=100.0):
        return cell(es, lambda e: e.mean.get(k), scale)

    # Table 1: per scene IR / FMR / RR
    scenes = sorted({s for es in base.values() for e in es for s in e.summary.get("per_scene", {})})
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{Per-scene results (\%), {_tex_escape(proto_txt)}.}}",
             r"\label{tab:per-scene}", r"\begin{tabular}{l" + "ccc" * len(base) + "}", r"\toprule",
             "Scene & " + " & ".join(rf"\multicolumn{{3}}{{c}}{{{_row_name(es[0])}}}" for es in base.values())
             + r" \\", " & " + " & ".join(["IR & FMR & RR"] * len(base)) + r" \\", r"\midrule"]
    mean_row = "Mean" if entries[0].aggregate == "mean-over-scenes" else "Mean over pairs"
    for scene in scenes + [mean_row]:
        cells = []
        for es in base.values():
            pick = (lambda e, k: e.mean.get(k)) if scene == mean_row else (
                lambda e, k: (e.summary["per_scene"].get(scene) or {}).get(k))
            cells += [_fmt(cell(es, lambda e: pick(e, k))) for k in ("ir", "fmr", "rr")]
        if scene == mean_row:
            lines.append(r"\midrule")
        lines.append(_tex_escape(scene) + " & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"] + ([rf"\par\smallskip{{\footnotesize {dagger}}}"] if dagger else [])
    lines.append(r"\end{table}")
    save("table1_per_scene.tex", "\n".join(lines) + "\n")

    # Table 2: PIR / IR / FMR / RR
    rows = [(_tex_escape(name), [vals.get(k) for k in ("pir", "ir", "fmr", "rr")], True) for name, vals in rep]
    rows += [(_row_name(es[0]), [mos(es, k) for k in ("pir", "ir", "fmr", "rr")], es[0].oracle) for es in base.values()]
    headline = entries[0].aggregate.replace("-", " ")
    save("table2_summary.tex", _table(f"Dataset summary (\\%, {headline}), {_tex_escape(proto_txt)}.", "tab:summary",
                                      ["PIR", "IR", "FMR", "RR"], rows, ["max"] * 4, [1] * 4, dagger))
    # Table 3: comparison with pose errors
    rows = [(_tex_escape(name), [vals.get(k) for k in ("ir", "fmr", "rr")] + [None, None], True) for name, vals in rep]
    rows += [(_row_name(es[0]), [mos(es, "ir"), mos(es, "fmr"), mos(es, "rr"), mos(es, "rre_deg", 1.0),
                                 mos(es, "rte_m")], es[0].oracle)
             for es in base.values()]
    save("table3_comparison.tex", _table(f"Method comparison, {_tex_escape(proto_txt)}. RRE in degrees and RTE in cm "
                                         "over registered pairs.", "tab:comparison",
                                         ["IR (\\%)", "FMR (\\%)", "RR (\\%)", "RRE", "RTE"], rows,
                                         ["max", "max", "max", "min", "min"], [1, 1, 1, 2, 2], dagger))
    # Table 7: IR under occlusion
    levels = sorted({e.occlusion for e in entries})
    rows = []
    for m in methods:
        first = next(e for e in entries if e.label == m)
        rows.append((_row_name(first), [mos(runs[(m, lv)], "ir") if (m, lv) in runs else None for lv in levels],
                     first.oracle))
    save("table7_occlusion.tex", _table(f"Inlier ratio (\\%) under occlusion, {_tex_escape(proto_txt)}.",
                                        "tab:occlusion", [f"{lv:g}" for lv in levels], rows, ["max"] * len(levels),
                                        [1] * len(levels), dagger))
    # Table 9: efficiency
    rows = []
    for es in base.values():
        ckpt = es[0].summary["matcher"].get("checkpoint")
        rows.append((_row_name(es[0]), [mos(es, "rr"), cell(es, lambda e: e.summary.get("matcher_time_s_median"), 1000.0),
                                        _checkpoint_weights_m(ckpt), _checkpoint_mb(ckpt),
                                        cell(es, lambda e: e.summary.get("peak_rss_mb_max"), 1.0),
                                        cell(es, lambda e: e.summary.get("peak_mem_mb_max"), 1.0),
                                        cell(es, lambda e: training_hours(e.summary["matcher"].get("checkpoint")),
                                             1.0)],
                     es[0].oracle))
    save("table9_efficiency.tex", _table(f"Efficiency, {_tex_escape(proto_txt)}: RR (\\%), median matcher time per "
                                         "pair (ms), weights (millions of values in the checkpoint), model size "
                                         "(MB), RSS: the largest peak resident set of the predicting process while "
                                         "matching a pair (MB: weights, activations and data; -- for predictions "
                                         "made before it was recorded), Heap: peak memory of the match (MB; CUDA "
                                         "peak on GPU, traced Python/numpy heap on CPU, which misses torch's CPU "
                                         "tensors), training (summed step time of the checkpoint's whole training "
                                         "chain, hours).",
                                         "tab:efficiency", ["RR", "Time", "Weights", "Size", "RSS", "Heap",
                                                            "Train (h)"],
                                         rows, ["max", "min", "", "min", "min", "min", ""], [1, 1, 2, 1, 0, 1, 2],
                                         dagger))
    if delta_against is not None:
        save("table_delta.tex", delta_table(runs, methods, levels, delta_against, proto_txt, boot))
    if figures:
        from .report_figures import correspondence_view, error_cdfs, occlusion_curves

        written.append(occlusion_curves(entries, out / "occlusion.png"))
        written.append(error_cdfs([es[0] for es in base.values()], out / "rre_rte_cdf.png"))
        for es in base.values() if correspondences else ():
            written.append(correspondence_view(es[0], out / f"correspondences_{file_slug(es[0].label)}.png"))
    return written


def paired_deltas(runs: dict[tuple[str, float], list[Entry]], methods: list[str], levels: list[float],
                  baseline: str, boot: int = 2000) -> dict[str, dict[float, dict]]:
    """``{method: {level: compare(baseline, method)}}`` for every method but ``baseline`` and every
    occlusion level both have (:func:`i2pbench.compare.compare`: paired differences over pairs,
    bootstrap 95 % intervals, seeds resampled too)."""
    return {m: {lv: compare([e.eval_dir for e in runs[(baseline, lv)]], [e.eval_dir for e in runs[(m, lv)]],
                            boot=boot, labels=(baseline, m))
                for lv in levels if (baseline, lv) in runs and (m, lv) in runs}
            for m in methods if m != baseline}


def protocol_caption(proto: dict) -> str:
    """The protocol as every table caption names it (``protocol NAME vVERSION``), from a summary's
    ``protocol`` block."""
    return f"protocol {proto['name']} v{proto['version']}"


def delta_cell(result: dict | None, metric: str) -> tuple[str, bool]:
    """``("+d [lo, hi]", interval excludes 0)`` in points for one compare result, ``("--", False)``
    where the metric was not compared."""
    d = (result or {}).get("metrics", {}).get(metric)
    if d is None:
        return "--", False
    lo, hi = (100 * x for x in d["ci95"])
    return f"{100 * d['delta']:+.1f} [{lo:+.1f}, {hi:+.1f}]", lo > 0 or hi < 0


def delta_table(runs: dict[tuple[str, float], list[Entry]], methods: list[str], levels: list[float],
                baseline: str, proto_txt: str, boot: int = 2000) -> str:
    """Each method minus ``baseline`` (IR and RR, points, mean over pairs) at every occlusion level
    both have, with the paired bootstrap 95 % interval; an interval that excludes 0 is bold."""
    return delta_tex(paired_deltas(runs, methods, levels, baseline, boot), levels, baseline, proto_txt)


def delta_tex(deltas: dict[str, dict[float, dict]], levels: list[float], baseline: str, proto_txt: str,
              label: str = "tab:delta") -> str:
    """The LaTeX table of :func:`paired_deltas`' result (see :func:`delta_table`)."""
    lines = [r"\begin{table}[t]", r"\centering",
             rf"\caption{{Difference to {_tex_escape(baseline)} (points, mean over pairs) with 95\% bootstrap "
             rf"intervals over pairs and seeds, {_tex_escape(proto_txt)}; bold: the interval excludes 0.}}",
             rf"\label{{{label}}}", r"\begin{tabular}{ll" + "c" * len(levels) + "}", r"\toprule",
             "Method & Metric & " + " & ".join(f"occl. {lv:g}" for lv in levels) + r" \\", r"\midrule"]
    for m, res in deltas.items():
        for metric in ("ir", "rr"):
            cells = []
            for lv in levels:
                text, bold = delta_cell(res.get(lv), metric)
                cells.append(rf"\textbf{{{text}}}" if bold else text)
            lines.append(f"{_tex_escape(m)} & {metric.upper()} & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def _checkpoint_file(ckpt: str | None) -> Path | None:
    """A row's checkpoint: the path as recorded, else the same path in the repository (a relative
    ``checkpoints/x.pt`` read from another folder), else, for a path recorded in another clone
    (``/elsewhere/checkpoints/x.pt``), the repository's ``checkpoints/x.pt``."""
    if not ckpt:
        return None
    repo = Path(__file__).resolve().parents[1]
    recorded = Path(ckpt)
    candidates = [recorded, repo / recorded]
    if "checkpoints" in recorded.parts[:-1]:
        i = len(recorded.parts) - 1 - recorded.parts[::-1].index("checkpoints")
        candidates.append(repo.joinpath(*recorded.parts[i:]))
    for p in candidates:
        if p.is_file():
            return p
    return None


def training_hours(ckpt: str | None, _depth: int = 0) -> float | None:
    """Summed training step time in hours of a row's checkpoint, its whole chain: a trainer's
    ``model.pt`` reads the ``train_log.csv`` beside it and adds the run it was started from
    (``run.json``'s ``init``); a zoo file (``checkpoints/zoo.toml``) gives its recorded
    ``cpu_hours``. None when neither says (a file from elsewhere). A logged step longer than 10x
    the run's median counts as the median: its wall time held a stopped or starved process
    (``kill -STOP``, a suspended machine), not training work."""
    import csv
    import json

    from .zoo import ZooError, load_zoo

    p = _checkpoint_file(ckpt)
    if p is None or _depth > 8:
        return None
    log, run = p.parent / "train_log.csv", p.parent / "run.json"
    if p.name == "model.pt" and log.is_file():
        try:
            with log.open(newline="") as f:
                steps = np.array([float(r["time_s"]) for r in csv.DictReader(f)])
            median = float(np.median(steps)) if len(steps) else 0.0
            hours = float(np.where(steps > 10 * median, median, steps).sum()) / 3600
            init = json.loads(run.read_text())["config"].get("init") if run.is_file() else None
        except (OSError, KeyError, ValueError, TypeError):
            return None
        if init:
            before = training_hours(init, _depth + 1)
            return None if before is None else hours + before
        return hours
    try:
        zoo = load_zoo()
    except (ZooError, OSError):
        return None
    from .files import file_sha256

    for e in zoo.values():   # the zoo file itself, or a copy of it elsewhere (another clone): same content
        if e.path.is_file() and (e.path.resolve() == p.resolve() or (p.name == e.file and file_sha256(p) == e.sha256)):
            return e.cpu_hours
    return None


def _checkpoint_mb(ckpt: str | None) -> float | None:
    """A row's checkpoint size in MB (None when the file is not found)."""
    p = _checkpoint_file(ckpt)
    return None if p is None else p.stat().st_size / 2**20


def _checkpoint_weights_m(ckpt: str | None) -> float | None:
    """Millions of floating-point values in a row's checkpoint state dict (its ``model``, or the
    file itself when it is a bare state dict): the learned parameters plus the few fixed
    buffers (KPConv kernel points, BatchNorm statistics). None when the file is not found or
    not a checkpoint."""
    import torch

    from .files import load_torch_file

    p = _checkpoint_file(ckpt)
    if p is None:
        return None
    try:
        ckpt_dict = load_torch_file(p)
    except Exception:   # an unreadable row's file: the cell stays empty, the table is still written
        return None
    state = ckpt_dict.get("model", ckpt_dict) if isinstance(ckpt_dict, dict) else None
    if not isinstance(state, dict):
        return None
    return sum(v.numel() for v in state.values() if torch.is_tensor(v) and v.is_floating_point()) / 1e6


def file_slug(text: str) -> str:
    """``text`` as a file-name part: letters and digits kept, everything else `_`, at most 60 characters."""
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")[:60]
