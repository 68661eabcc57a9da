"""prepare on the shared real 7-Scenes frames (600 frames of redkitchen seq-01); skipped without them."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import REDKITCHEN, need
from scipy.spatial import cKDTree

from i2pbench.files import depth_to_metres, read_depth_raw
from i2pbench.manifest import read_pairs
from i2pbench.prepare import prepare
from i2pbench.protocol import load_protocol

pytestmark = pytest.mark.shared_data


@pytest.fixture(scope="module")
def mini(real_mini):
    return real_mini


def independent_overlap(prepared, row, wrong_direction=False):
    """Every valid pixel, the fragment moved by cloud_to_image (the forward direction, not prepare's inverse)."""
    depth = depth_to_metres(read_depth_raw(prepared / row["depth_file"]))
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    k = row["intrinsics"]
    pix = np.stack([(u - k[0, 2]) * z / k[0, 0], (v - k[1, 2]) * z / k[1, 1], z], axis=1)
    t = row["cloud_to_image"] if not wrong_direction else np.linalg.inv(row["cloud_to_image"])
    cloud = np.load(prepared / row["cloud_file"]).astype(np.float64) @ t[:3, :3].T + t[:3, 3]
    d, _ = cKDTree(cloud).query(pix, distance_upper_bound=0.0375)
    return float(np.isfinite(d).mean())


def test_mini_pairs_fragments_and_split_boundary(mini):
    s = mini.summary
    assert s["frames"]["found"] == 600 and s["frames"]["valid"] == 600
    assert s["fragments"]["written"] == 24 and s["fragments"]["points_min"] > 1000
    assert s["pairs"]["train"] > 0 and s["pairs"]["test"] > 0
    for r in mini.pairs:
        # frames 0-399 train, 400-599 test, and no pair crosses the boundary
        assert (r["image_frame"] < 400) == (r["cloud_frame"] < 400) == (r["split"] == "train")
        assert r["overlap"] >= 0.5
        assert len(np.load(mini.out / r["cloud_file"])) == r["num_points"] > 0


def test_recorded_overlap_matches_an_independent_recomputation(mini):
    rows = read_pairs(mini.out)
    others = [r for r in rows if r["image_frame"] != r["cloud_frame"]]
    assert len(others) >= 10
    sample = others[:: max(1, len(others) // 12)] + [r for r in rows if r["image_frame"] == r["cloud_frame"]][:3]
    right, wrong = [], []
    for r in sample:
        ov = independent_overlap(mini.out, r)
        assert abs(ov - r["overlap"]) < 0.05, (r["pair_id"], ov, r["overlap"])
        if r["image_frame"] != r["cloud_frame"]:
            right.append(ov)
            wrong.append(independent_overlap(mini.out, r, wrong_direction=True))
    # the inverse transform explains the data much worse: cloud_to_image really maps cloud -> camera
    assert np.mean(right) > np.mean(wrong) + 0.1, (np.mean(right), np.mean(wrong))


def test_mini_rerun_in_a_fresh_folder_is_byte_identical(mini, tmp_path):
    again = prepare(REDKITCHEN, tmp_path / "again", load_protocol("7scenes-mini"), workers=2, show_progress=False)
    for name in ("pairs.jsonl", "summary.json"):
        assert (again.out / name).read_bytes() == (mini.out / name).read_bytes(), name


def test_cli_prepare_official_7scenes(tmp_path):
    out = tmp_path / "official"
    proc = subprocess.run([sys.executable, "-m", "i2pbench.cli", "prepare", "7scenes", "--raw", str(need(REDKITCHEN)),
                           "--out", str(out), "--export-matr-metadata"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["protocol"]["name"] == "7scenes"
    assert s["pairs"]["train"] > 0 and s["pairs"]["test"] == 0  # seq-01 is an official train sequence
    rows = read_pairs(out)
    assert all(r["split"] == "train" for r in rows)
    assert (out / "metadata" / "train-full.pkl").is_file()
    for r in rows[:: max(1, len(rows) // 4)]:
        assert abs(independent_overlap(out, r) - r["overlap"]) < 0.05
