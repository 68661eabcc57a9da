"""The analysis scripts under scripts/ that the reports quote: their arithmetic on hand-built rows."""

import importlib.util
import math
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    """Import scripts/NAME.py as its command line does: with scripts/ on the path (they share helpers)."""
    if str(ROOT / "scripts") not in sys.path:
        sys.path.insert(0, str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_failure_modes_bucket_each_pair_once_by_its_pose_error():
    mod = _load("rr_failure_modes")
    res = pd.DataFrame({
        "pair_id": ["a", "b", "c", "d", "e"],
        "rr": [1.0, 0.0, 0.0, 0.0, 0.0],
        "rmse_m": [0.04, 0.15, 0.199, 0.8, math.nan],   # threshold 0.1: c is still a near miss
        "ir": [0.5, 0.3, 0.2, 0.1, 0.0],
        "n_corr": [300, 280, 250, 200, 3],
    })
    got = {name.split(" (")[0]: list(g["pair_id"]) for name, g in mod.buckets(res, 0.1)}
    assert got == {"registered": ["a"], "near miss": ["b", "c"], "far off": ["d"], "no pose": ["e"]}
