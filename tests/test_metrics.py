"""Metrics on cases small enough to check by hand."""

import numpy as np
from scenes import K, box_scene, known_transform, rotation_z

from i2pbench.evaluate import eval_settings, evaluate_pair
from i2pbench.geometry import project_points
from i2pbench.metrics import (
    correspondence_residuals_m,
    inlier_ratio,
    patch_inlier_ratio,
    rmse_m,
    rotation_error_deg,
    translation_error_m,
)
from i2pbench.pose import solve
from i2pbench.protocol import load_protocol
from i2pbench.types import Correspondences

S = eval_settings(load_protocol("7scenes"), "opencv", 1)


def exact(pair, cam_pts, n=None):
    px, _ = project_points(cam_pts, K)
    sel = slice(None) if n is None else slice(0, n)
    return Correspondences(px[sel].astype(np.float32), pair.points[sel], np.ones(len(px[sel]), np.float32))


def test_identity_pose_exact_matches():
    pair, target, cam = box_scene()
    row = evaluate_pair(exact(pair, cam), pair, target, S)
    assert row["ir"] == 1.0 and row["fmr"] == 1.0 and row["rr"] == 1.0
    assert row["rre_deg"] < 0.01 and row["rte_m"] < 1e-3


def test_known_transform_is_recovered():
    t = known_transform()
    pair, target, cam = box_scene(t)
    row = evaluate_pair(exact(pair, cam), pair, target, S)
    assert row["rr"] == 1.0 and row["rre_deg"] < 0.05 and row["rte_m"] < 2e-3
    pose = solve("opencv", exact(pair, cam).pixels, pair.points, K)
    assert pose.success and np.allclose(pose.cam_from_cloud, t, atol=2e-3)
    pose = solve("pycolmap", exact(pair, cam).pixels, pair.points, K, seed=1)
    assert pose.success and np.allclose(pose.cam_from_cloud, t, atol=2e-3)


def test_one_outlier_in_ten():
    pair, target, cam = box_scene(known_transform())
    c = exact(pair, cam, n=10)
    c.points = c.points.copy()
    c.points[3] = c.points[3] + np.float32([0.0, 0.0, 0.2])  # 20 cm off: an outlier
    res = correspondence_residuals_m(c.pixels, c.points, target.depth, K, target.cam_from_cloud)
    assert np.argmax(res) == 3 and abs(res[3] - 0.2) < 1e-5 and np.all(np.delete(res, 3) < 1e-4)
    assert inlier_ratio(res) == 0.9


def test_pixel_without_depth_and_outside_the_image_are_outliers():
    pair, target, cam = box_scene()
    pts = np.float32([[0, 0, 2.0], [0, 0, 2.0], [0, 0, 2.0]])
    pixels = np.float32([[5, 5], [320, 240], [700, 10]])  # (5, 5) is in the hole, (700, 10) is outside
    res = correspondence_residuals_m(pixels, pts, target.depth, K, target.cam_from_cloud)
    assert np.isinf(res[0]) and np.isinf(res[2]) and np.isfinite(res[1])
    assert inlier_ratio(np.zeros(0)) == 0.0


def test_fewer_than_four_and_failed_pnp_are_not_registered():
    pair, target, cam = box_scene()
    row = evaluate_pair(exact(pair, cam, n=3), pair, target, S)
    assert row["rr"] == 0.0 and "fewer than 4" in row["pnp_failure"] and row["ir"] == 1.0
    same = Correspondences(np.tile(np.float32([[320, 240]]), (20, 1)), np.tile(pair.points[:1], (20, 1)),
                           np.ones(20, np.float32))  # degenerate: one point repeated
    row = evaluate_pair(same, pair, target, S)
    assert row["rr"] == 0.0
    assert evaluate_pair(Correspondences.empty(), pair, target, S)["rr"] == 0.0


def test_pose_errors_by_hand():
    assert abs(rotation_error_deg(np.eye(3), rotation_z(10.0)) - 10.0) < 1e-9
    assert rotation_error_deg(rotation_z(33.0), rotation_z(33.0)) == 0.0
    # a GT rotation scaled by 1e-4 (as 7-Scenes poses are) still gives 0, not ~1.4 degrees
    assert rotation_error_deg(rotation_z(5.0) * 0.9999, rotation_z(5.0)) < 1e-6
    assert translation_error_m([0, 0, 0], [0.03, 0.04, 0]) == 0.05
    pts = np.float32([[0, 0, 0], [1, 0, 0]])
    moved = np.eye(4)
    moved[:3, 3] = [0, 0.1, 0]
    assert abs(rmse_m(pts, np.eye(4), moved) - 0.1) < 1e-7
    assert patch_inlier_ratio([[0, 1], [2, 3]], [[0, 1]]) == 1 / (2 + 1e-12) and patch_inlier_ratio([], [[0, 1]]) == 0.0


def test_pir_counts_duplicate_pairs_once_with_the_reference_denominator():
    """The reference scores a 0/1 pair matrix: hits / (predicted + 1e-12)."""
    gt = [[0, 1], [2, 3]]
    assert patch_inlier_ratio([[0, 1], [0, 1], [0, 1], [5, 5]], gt) == 1 / (2 + 1e-12)   # not 3/4
    half = [[i, i] for i in range(48)] + [[100 + i, 0] for i in range(48)]
    pir = patch_inlier_ratio(half, [[i, i] for i in range(48)])
    assert pir < 0.5 and abs(pir - 0.5) < 1e-12          # an exact 48/96 is below PMR's 0.5 threshold


def test_ransac_seeds_shuffle_input_order():
    pair, target, cam = box_scene(known_transform())
    c = exact(pair, cam)
    s = dict(S, ransac_seeds=3)
    row = evaluate_pair(c, pair, target, s)
    assert row["rr"] == 1.0 and row["rr_std"] == 0.0


def test_mutual_ground_truth_equals_the_plain_definition():
    """The bounded, point-first search gives exactly the pairs of the textbook mutual-NN test."""
    from scipy.spatial import cKDTree

    from i2pbench.geometry import backproject_depth, project_points, transform_points
    from i2pbench.groundtruth import pixel_point_mutual

    pair, target, _ = box_scene(known_transform(), stride=5)
    rng = np.random.default_rng(0)
    pts = pair.points + rng.normal(0, 0.01, pair.points.shape).astype(np.float32)  # noisy, not on pixels
    pts = np.concatenate([pts, rng.uniform(-3, 3, (500, 3)).astype(np.float32)])  # and far-away points
    rc, idx = pixel_point_mutual(target.depth, pts, K, target.cam_from_cloud)
    img, prc = backproject_depth(target.depth, K)
    cloud = transform_points(target.cam_from_cloud, pts.astype(np.float64))
    d, a = cKDTree(cloud).query(img.astype(np.float64))
    _, b = cKDTree(img.astype(np.float64)).query(cloud)
    i = np.flatnonzero((b[a] == np.arange(len(img))) & (d < 0.0375))
    proj, _ = project_points(cloud[a[i]], K)
    ok = np.linalg.norm(prc[i] - np.trunc(proj[:, ::-1]), axis=1) < 8
    want = set(zip(prc[i][ok, 0].tolist(), prc[i][ok, 1].tolist(), a[i][ok].tolist()))
    got = set(zip(rc[:, 0].tolist(), rc[:, 1].tolist(), idx.tolist()))
    assert len(want) > 1000 and got == want


def test_raw_rre_keeps_the_reference_floor_on_scaled_rotations():
    """A ground-truth rotation scaled by 1 - 1e-4 (as 7-Scenes' are): the reference's raw formula
    reports ~1.1 degrees for a perfect estimate; ours (projected to SO(3)) reports 0."""
    from i2pbench.metrics import rotation_error_deg, rotation_error_raw_deg

    r = np.eye(3) * (1 - 1e-4)
    assert rotation_error_deg(r, np.eye(3)) < 1e-6
    raw = rotation_error_raw_deg(r, np.eye(3))
    assert abs(raw - np.degrees(np.arccos(1 - 1.5e-4))) < 1e-6 and raw > 0.9
