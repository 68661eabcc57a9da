"""Evaluated runs as report rows: which evaluation of a run folder is quoted, and whether rows
measured the same thing. Shared by ``report`` and ``compare`` (neither imports the other's module
for these)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path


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

    @cached_property
    def run_info(self) -> dict:
        """The run's ``run.json``, read once ({} when it is missing or unreadable)."""
        try:
            return json.loads((self.eval_dir.parent / "run.json").read_text())
        except (OSError, ValueError):
            return {}

    @property
    def query_depth(self) -> bool:
        """The matcher was given the query depth (run.json; a run written before the field: False)."""
        return bool(self.run_info.get("query_depth"))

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


def _matches(have: dict, want: dict[str, str]) -> bool:
    """Whether evaluation settings ``have`` (an eval.json) hold every ``want`` value (numbers compared as numbers)."""
    for k, v in want.items():
        if k not in have:
            return False
        h = have[k]
        if isinstance(h, (int, float)) and not isinstance(h, bool):
            try:
                if float(v) != float(h):
                    return False
            except ValueError:
                return False
        elif str(h) != v:
            return False
    return True


def parse_evaluation(text: str | None) -> dict[str, str] | None:
    """``solver=opencv,ransac_seeds=5`` -> {"solver": "opencv", "ransac_seeds": "5"} (None stays None)."""
    if text is None:
        return None
    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ReportError(f"--evaluation {text!r}: expected key=value[,key=value] (e.g. ransac_seeds=5)")
        out[key.strip()] = value.strip()
    return out


def run_evaluation(run: Path, evaluation: dict[str, str] | None = None) -> Path:
    """The one evaluation of a run folder that a report or a comparison quotes: the only one, or
    the one whose settings (``eval.json``) match ``evaluation``. A run with several evaluations
    and none named is refused, listing them: which one is quoted is never guessed (a newest-first
    rule once swapped 5-order RR for 1-order RR after an unrelated re-run of ``eval``)."""
    settings = {p.parent: json.loads((p.parent / "eval.json").read_text())
                for p in sorted(run.glob("eval-*/summary.json")) if (p.parent / "eval.json").is_file()}
    found = [e for e, have in settings.items() if not evaluation or _matches(have, evaluation)]
    if not found:
        named = f" with {','.join(f'{k}={v}' for k, v in evaluation.items())}" if evaluation else ""
        raise ReportError(f"{run}: no evaluation{named} found (run `i2pbench eval` or `i2pbench evaluate` first)")
    if len(found) > 1:
        listed = "; ".join(f"{e.name} (solver={settings[e].get('solver')},ransac_seeds={settings[e].get('ransac_seeds')})"
                           for e in found)
        raise ReportError(f"{run} has {len(found)} evaluations ({listed}); name the one to quote with "
                          "--evaluation, e.g. --evaluation ransac_seeds=5")
    return found[0]


def find_entries(path: Path, label: str | None = None, evaluation: dict[str, str] | None = None) -> list[Entry]:
    """Eval folders under ``path``: an eval folder itself, a run folder (its evaluation, see
    :func:`run_evaluation`) or an ``i2pbench eval --out`` folder (each occlusion level's run)."""
    path = Path(path)
    if (path / "summary.json").is_file() and (path / "eval.json").is_file():
        evals = [path]
    elif (path / "run.json").is_file():
        evals = [run_evaluation(path, evaluation)]
    else:
        evals = []
        for run in sorted(path.glob("occlusion-*")):
            evals += [e.eval_dir for e in find_entries(run, evaluation=evaluation)]
    if not evals:
        raise ReportError(f"{path}: no evaluation found (run `i2pbench eval` or `i2pbench evaluate` first)")
    out = []
    for e in evals:
        s = json.loads((e / "summary.json").read_text())
        out.append(Entry(label or _method_label(s), s, e))
    return out


def _run_data(e: Entry) -> str | None:
    """The prepared folder an entry's predictions were made on (its run.json)."""
    return e.run_info.get("config", {}).get("data")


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
