"""Tests that pin what evaluation computes: hand-computed metrics under non-default thresholds, the
RMSE boundary, the PnP settings as OpenCV receives them, the solver's failure paths, the mean over
two scenes, RANSAC input orders that matter, every pair status, and the harness's own point nodes."""

import json
import shutil

import cv2
import numpy as np
import pytest
from scenes import box_scene, known_transform

from i2pbench import evaluate as evaluate_mod
from i2pbench import pose as pose_mod
from i2pbench.evaluate import evaluate, evaluate_pair, patch_metrics
from i2pbench.geometry import invert_rigid, transform_points
from i2pbench.metrics import rmse_m
from i2pbench.pose import PoseResult
from i2pbench.predict import predict
from i2pbench.types import Correspondences


def _settings(**kw):
    s = {"solver": "opencv", "ransac_seeds": 1, "inlier_threshold_m": 0.05, "fmr_threshold": 0.1,
         "rmse_threshold_m": 0.1, "pnp_reprojection_px": 8.0, "pnp_max_iterations": 50000, "pnp_confidence": 0.99}
    return s | kw


RESIDUALS = np.array([0.0, 0.01, 0.02, 0.03, 0.04, 0.06, 0.08, 0.1, 0.2, 0.3])


def _known_residuals():
    """Ten correspondences whose 3D residuals are exactly RESIDUALS (metres): exact pixel-point
    pairs of the box scene, each point then moved along the camera's x axis."""
    t = known_transform()
    pair, target, cam = box_scene(t)
    rows = np.arange(0, 480, 8)[:, None].repeat(80, 1).ravel()
    cols = np.arange(0, 640, 8)[None, :].repeat(60, 0).ravel()
    pick = np.flatnonzero((target.depth[rows, cols] > 0))[1000:1000 + len(RESIDUALS) * 37:37]
    r, c = rows[pick], cols[pick]
    z = target.depth[r, c].astype(np.float64)
    k = pair.intrinsics
    cam_pts = np.stack([(c - k.cx) * z / k.fx, (r - k.cy) * z / k.fy, z], 1)
    cam_pts[:, 0] += RESIDUALS
    pts = transform_points(invert_rigid(t), cam_pts).astype(np.float32)
    corr = Correspondences(np.stack([c, r], 1).astype(np.float32), pts, np.ones(len(pts), np.float32))
    return corr, pair, target


def test_ir_and_fmr_follow_their_thresholds(monkeypatch):
    corr, pair, target = _known_residuals()
    monkeypatch.setattr(evaluate_mod, "solve", lambda *a, **k: PoseResult(False, np.eye(4), 0, "stub"))
    assert evaluate_pair(corr, pair, target, _settings())["ir"] == pytest.approx(0.5)        # < 5 cm: 5 of 10
    row = evaluate_pair(corr, pair, target, _settings(inlier_threshold_m=0.035, fmr_threshold=0.45))
    assert row["ir"] == pytest.approx(0.4) and row["fmr"] == 0.0                             # 4 of 10; 0.4 < 0.45
    row = evaluate_pair(corr, pair, target, _settings(inlier_threshold_m=0.15, fmr_threshold=0.8))
    assert row["ir"] == pytest.approx(0.8) and row["fmr"] == 1.0                             # IR >= FMR threshold


def test_registration_is_strictly_below_the_rmse_threshold(monkeypatch):
    corr, pair, target = _known_residuals()
    est = target.cam_from_cloud.copy()
    est[:3, 3] += [0.03, 0.0, 0.04]                         # every point moved by 5 cm: RMSE 0.05
    e = rmse_m(pair.points, target.cam_from_cloud, est)
    assert e == pytest.approx(0.05)
    monkeypatch.setattr(evaluate_mod, "solve", lambda *a, **k: PoseResult(True, est, 10, ""))
    at = evaluate_pair(corr, pair, target, _settings(rmse_threshold_m=e))
    above = evaluate_pair(corr, pair, target, _settings(rmse_threshold_m=float(np.nextafter(e, 1.0))))
    assert at["rr"] == 0.0 and np.isnan(at["rte_m"]) and at["rmse_m"] == pytest.approx(e)
    assert above["rr"] == 1.0 and above["rte_m"] == pytest.approx(0.05) and above["rre_deg"] == pytest.approx(0.0, abs=1e-6)


def test_pnp_settings_reach_opencv(monkeypatch):
    corr, pair, target = _known_residuals()
    seen = {}

    def fake(obj, img, k, dist, **kw):
        seen.update(kw, k=k)
        return False, None, None, None

    monkeypatch.setattr(cv2, "solvePnPRansac", fake)
    row = evaluate_pair(corr, pair, target, _settings(pnp_reprojection_px=3.5, pnp_max_iterations=1234,
                                                      pnp_confidence=0.9))
    assert seen["iterationsCount"] == 1234 and seen["reprojectionError"] == 3.5 and seen["confidence"] == 0.9
    assert seen["flags"] == cv2.SOLVEPNP_P3P and np.allclose(seen["k"], pair.intrinsics.matrix)
    assert row["rr"] == 0.0 and row["pnp_failures"] == 1 and row["pnp_failure"] == "RANSAC found no pose"


def test_solver_failure_paths_are_failures_with_their_reason(monkeypatch):
    corr, pair, target = _known_residuals()

    def raises(*a, **k):
        raise cv2.error("OpenCV(4.x) solvepnp.cpp:1 error: (-215) bad input in function 'solvePnPRansac'")

    monkeypatch.setattr(cv2, "solvePnPRansac", raises)
    res = pose_mod.solve_pnp_opencv(corr.pixels, corr.points, pair.intrinsics)
    assert not res.success and res.reason.startswith("OpenCV error:") and "bad input" in res.reason
    monkeypatch.setattr(cv2, "solvePnPRansac", lambda *a, **k: (True, np.zeros(3), np.zeros(3), None))
    res = pose_mod.solve_pnp_opencv(corr.pixels, corr.points, pair.intrinsics)
    assert not res.success and res.reason == "RANSAC found no pose"
    monkeypatch.setattr(cv2, "solvePnPRansac", lambda *a, **k: (True, np.full(3, np.nan), np.zeros(3), np.arange(5)))
    assert not pose_mod.solve_pnp_opencv(corr.pixels, corr.points, pair.intrinsics).success
    res = pose_mod.solve_pnp_opencv(corr.pixels[:3], corr.points[:3], pair.intrinsics)
    assert not res.success and "fewer than 4" in res.reason


@pytest.fixture
def two_scenes(many_pairs, tmp_path):
    """The 5-frame-window folder with its first test pairs relabelled as a second scene (a two-scene manifest)."""
    dst = tmp_path / "data"
    shutil.copytree(many_pairs.out, dst, ignore=shutil.ignore_patterns("cache"))
    lines = (dst / "pairs.jsonl").read_text().splitlines()
    rows = [json.loads(line) for line in lines]
    test = [i for i, r in enumerate(rows) if r["split"] == "test"]
    assert len(test) >= 6
    for i in test[:2]:
        rows[i]["scene"] = "roomB"
    (dst / "pairs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return dst, [rows[i]["pair_id"] for i in test[:2]], [rows[i]["pair_id"] for i in test[2:]]


def test_mean_over_scenes_and_every_status_end_to_end(two_scenes, tmp_path):
    data, room_b, room_a = two_scenes
    run = predict(data, "oracle", tmp_path / "run", show_progress=False)
    pred = run / "predictions"
    for pid in room_b:                                  # room B: no usable prediction at all
        (pred / f"{pid}.npz").unlink()
    (pred / f"{room_b[1]}.error.json").write_text('{"error": "boom"}')     # one failed, one missing
    (pred / f"{room_a[0]}.npz").write_bytes(b"PK\x03\x04 truncated")         # unreadable
    s = json.loads((evaluate(run, show_progress=False) / "summary.json").read_text())
    assert s["status"] == {"ok": len(room_a) - 1, "missing": 1, "failed": 1, "unreadable": 1}
    n_a = len(room_a)
    rr_a = (n_a - 1) / n_a
    assert s["per_scene"]["roomB"]["rr"] == 0.0 and s["per_scene"]["roomB"]["ir"] == 0.0
    assert s["mean_over_scenes"]["rr"] == pytest.approx((rr_a + 0.0) / 2)
    assert s["mean_over_pairs"]["rr"] == pytest.approx((n_a - 1) / (n_a + 2))
    assert s["mean"] == s["mean_over_scenes"]           # the card's aggregate
    assert s["rr_over_ransac_seeds"]["mean"] == pytest.approx(s["mean_over_scenes"]["rr"])


def test_rr_over_ransac_seeds_when_the_input_order_matters(two_scenes, tmp_path):
    data = two_scenes[0]
    card = data / "protocol.toml"
    card.write_text(card.read_text().replace("pnp_max_iterations = 50000", "pnp_max_iterations = 12"))
    run = predict(data, "oracle", tmp_path / "run", params={"outlier_ratio": 0.5, "count": 400}, show_progress=False)
    ev = evaluate(run, ransac_seeds=6, show_progress=False)
    import pandas as pd

    df = pd.read_csv(ev / "results.csv")
    seeds = np.array([[int(x) for x in str(v).split()] for v in df["rr_by_seed"]], float)
    assert seeds.shape[1] == 6 and ((seeds.min(1) == 0) & (seeds.max(1) == 1)).any()   # an order changes the outcome
    s = json.loads((ev / "summary.json").read_text())
    per_seed = [np.mean([seeds[(df["scene"] == sc).to_numpy(), k].mean() for sc in sorted(set(df["scene"]))])
                for k in range(6)]
    assert s["rr_over_ransac_seeds"]["per_seed"] == pytest.approx(per_seed)
    assert s["rr_over_ransac_seeds"]["mean"] == pytest.approx(np.mean(per_seed))
    assert s["rr_over_ransac_seeds"]["std"] == pytest.approx(np.std(per_seed)) and np.std(per_seed) > 0
    assert np.allclose(df["rr"], seeds.mean(1)) and np.allclose(df["rr_std"], seeds.std(1))


def test_pir_falls_back_to_the_harness_point_nodes(tiny_synthetic):
    from i2pbench.loader import PreparedPairs
    from i2pbench.matcher import create_matcher
    from i2pbench.patches import point_nodes

    pairs = PreparedPairs(tiny_synthetic[2].out, "test")
    pair, target = pairs.load(0)
    corr = create_matcher("oracle", patches=True).setup().match(pair, target)
    inp = pairs.protocol.input
    nodes = point_nodes(pair.points, inp.node_base_voxel_m, inp.node_stages)[-1]
    assert np.array_equal(corr.extras["pcd_nodes"], nodes)
    without = Correspondences(corr.pixels, corr.points, corr.scores, {"patch_pairs": corr.extras["patch_pairs"]})
    assert patch_metrics(without, pair, target, pairs.protocol)["pir"] == pytest.approx(1.0)
    # with other nodes the same patch pairs are mostly wrong: the fallback is really the harness's nodes
    moved = dict(corr.extras, pcd_nodes=nodes[::-1].copy())
    assert patch_metrics(Correspondences(corr.pixels, corr.points, corr.scores, moved), pair, target,
                         pairs.protocol)["pir"] < 0.5
