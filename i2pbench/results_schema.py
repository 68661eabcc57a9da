"""The columns of ``results.csv`` (one row per pair) and how each is summarised, in one place.

Adding a metric is two edits: a :class:`Column` here (its value for a pair without a usable
prediction, and how scenes and the benchmark summarise it) and the line of
:func:`i2pbench.evaluate.evaluate_pair` that computes it. ``results.csv``, the per-scene values and
both means in ``summary.json``, and ``i2pbench compare`` (columns with ``compare=True``) follow.

Summaries (``how``):

- ``mean``: mean over the scene's pairs; a pair without a prediction counts with its ``failed`` value
  (IR = 0, not registered), as the published evaluation does.
- ``present``: mean over pairs that have the value (PIR needs the matcher's patch pairs); None
  when no pair has it.
- ``registered``: mean over registered pairs (RR > 0); None when none registered (RRE, RTE).
- ``""``: per-pair only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

NAN = float("nan")


@dataclass(frozen=True)
class Column:
    name: str
    failed: Any = NAN           # value for a pair with no usable prediction
    how: str = ""               # summary over pairs: "mean", "present", "registered" or ""
    compare: bool = False       # `i2pbench compare` reports paired differences of it
    help: str = ""


COLUMNS: tuple[Column, ...] = (
    Column("pair_id", help="pair id of the manifest"),
    Column("scene"),
    Column("overlap", help="image-fragment overlap of the manifest"),
    Column("status", help="ok, failed (matcher error), missing or unreadable prediction, bad_input (prepared "
                          "files that disagree with their manifest row)"),
    Column("error", "", help="why a bad_input pair could not be scored (names the file)"),
    Column("n_corr", 0, help="correspondences predicted"),
    Column("ir", 0.0, "mean", True, "inlier ratio: share of correspondences with 3D error < inlier_threshold_m"),
    Column("fmr", 0.0, "mean", True, "feature matching recall: IR >= fmr_threshold"),
    Column("pir", 0.0, "present", True, "patch inlier ratio of the coarse patch pairs"),
    Column("pmr", 0.0, "present", help="PIR >= 0.1"),
    Column("pmr_gt0", 0.0, help="PIR > 0"),
    Column("pmr_03", 0.0, help="PIR >= 0.3"),
    Column("pmr_05", 0.0, help="PIR >= 0.5"),
    Column("rr", 0.0, "mean", True, "registration recall: share of RANSAC repeats with RMSE < rmse_threshold_m"),
    Column("rr_std", 0.0, help="spread of registration over RANSAC repeats"),
    Column("rr_by_seed", help="registered (1/0) per RANSAC repeat, space-separated"),
    Column("rre_deg", NAN, "registered", help="relative rotation error (degrees, over registered repeats)"),
    Column("rre_raw_deg", NAN, "registered", help="the reference's RRE formula (no clip)"),
    Column("rte_m", NAN, "registered", help="relative translation error (metres)"),
    Column("rmse_m", NAN, help="median RMSE over RANSAC repeats (metres)"),
    Column("pnp_failures", 0, help="RANSAC repeats without a pose"),
    Column("pnp_failure", "", help="reason of the first"),
    Column("matcher_time_s", NAN, help="matcher wall time (seconds)"),
    Column("peak_mem_mb", NAN, help="peak memory of the prediction (MB; CUDA peak on GPU, traced Python heap on CPU)"),
    Column("peak_rss_mb", NAN, help="peak resident set of the predicting process while matching (MB; Linux)"),
    Column("harness_time_s", NAN, help="loading and evaluation wall time (seconds)"),
)
BY_NAME = {c.name: c for c in COLUMNS}
COMPARED = tuple(c.name for c in COLUMNS if c.compare)


def failed_row(ransac_seeds: int) -> dict:
    """Metric values of a pair without a usable prediction (IR 0, not registered)."""
    row = {c.name: c.failed for c in COLUMNS if c.name not in ("pair_id", "scene", "overlap", "status")}
    row["rr_by_seed"] = " ".join(["0"] * max(1, ransac_seeds))
    return row


def _summarise(g) -> dict:
    """Each summarised column over the pairs of ``g`` (a DataFrame of results rows)."""
    out: dict[str, Any] = {}
    registered = g[g["rr"] > 0]
    for c in COLUMNS:
        if c.how == "mean":
            out[c.name] = float(g[c.name].mean())
        elif c.how in ("present", "registered"):
            src = g if c.how == "present" else registered
            vals = src[c.name].dropna() if c.name in src else []
            out[c.name] = float(vals.mean()) if len(vals) else None
    return out


def aggregate(df) -> dict:
    """Per-scene values, their mean over scenes (the published convention) and the mean over pairs.

    Returns:
        ``{"per_scene": {scene: {"pairs", <column>...}}, "mean_over_scenes": {...}, "mean_over_pairs": {...}}``;
        a scene mean of a ``present`` / ``registered`` column skips scenes where it is None.
    """
    per_scene = {scene: {"pairs": int(len(g)), **_summarise(g)} for scene, g in df.groupby("scene", sort=True)}
    scenes = list(per_scene.values())
    mean_scenes = {}
    for c in COLUMNS:
        if c.how:
            vals = [s[c.name] for s in scenes if s[c.name] is not None]
            mean_scenes[c.name] = float(np.mean(vals)) if vals else None
    return {"per_scene": per_scene, "mean_over_scenes": mean_scenes, "mean_over_pairs": _summarise(df)}


def headline_mean(values_by_scene: dict[str, float], pairs_by_scene: dict[str, int], aggregate: str) -> float:
    """One number from per-scene values under the card's ``evaluation.aggregate``: the mean over
    scenes, or the pair-weighted mean (= the mean over pairs for a ``mean`` column)."""
    scenes = sorted(values_by_scene)
    if aggregate == "mean-over-pairs":
        w = np.array([pairs_by_scene[s] for s in scenes], float)
        return float(np.dot(w, [values_by_scene[s] for s in scenes]) / w.sum())
    return float(np.mean([values_by_scene[s] for s in scenes]))
