"""Patch-level ground truth against the reference fixture (README sections 4.5 and 4.7)."""

import numpy as np
import pytest

from i2pbench.patches import patch_ground_truth, point_nodes, point_patches
from i2pbench.types import Intrinsics


@pytest.fixture(scope="module")
def fixture_arrays(matr_fixture):
    return matr_fixture[1], matr_fixture[2]


def test_node_pyramid_sizes_match_the_reference(fixture_arrays):
    inp, out = fixture_arrays
    # the order of the reference's grid subsampling is a hash-map order: compare sizes and point sets
    levels = point_nodes(inp["points"])
    assert [len(x) for x in levels] == [20000, 5500, 1313, 338]
    ours = np.sort(levels[3].view([("", np.float32)] * 3), axis=0)
    ref = np.sort(out["gp_points_3"].view([("", np.float32)] * 3), axis=0)
    assert np.abs(ours.view(np.float32).reshape(-1, 3) - ref.view(np.float32).reshape(-1, 3)).max() < 1e-5


def test_point_patches_are_the_reference_partition(fixture_arrays):
    inp, out = fixture_arrays
    pp = point_patches(inp["points"], out["gp_points_3"])
    assert np.array_equal(pp.point_to_node, out["pcd_point_to_node"])
    assert np.array_equal(pp.sizes, out["pcd_node_sizes"]) and np.array_equal(pp.mask, out["pcd_node_masks"])
    # the kept points per node are the same sets; exact float32 ties may come in another order
    assert np.array_equal(np.sort(pp.knn_indices, 1), np.sort(out["pcd_node_knn_indices"], 1))
    assert (pp.knn_indices != out["pcd_node_knn_indices"]).any(1).sum() <= 25
    assert np.array_equal(pp.knn_mask, out["pcd_node_knn_masks"])


def test_patch_ground_truth_matches_the_reference(fixture_arrays):
    inp, out = fixture_arrays
    k = Intrinsics.from_matrix(inp["intrinsics"])
    gt = patch_ground_truth(inp["depth"], inp["points"], out["gp_points_3"], k, inp["transform"].astype(np.float64))
    assert np.array_equal(gt["img_node_mask"], out["img_node_masks"])
    assert np.array_equal(gt["img_node"], out["gt_img_node_corr_indices"])      # same pairs, same order
    assert np.array_equal(gt["pcd_node"], out["gt_pcd_node_corr_indices"])
    assert np.array_equal(gt["level"], out["gt_img_node_corr_levels"])
    assert np.abs(gt["img_overlap"] - out["gt_img_node_corr_overlaps"]).max() < 1e-6
    assert np.abs(gt["pcd_overlap"] - out["gt_pcd_node_corr_overlaps"]).max() < 1e-6


def test_nearest_per_group_keeps_the_nearest_support_and_the_first_listed_among_ties():
    from i2pbench.patches import _nearest_per_group

    rng = np.random.default_rng(0)
    for _ in range(50):
        n = int(rng.integers(1, 200))
        q, g, s = rng.integers(0, 15, n), rng.integers(0, 4, n), rng.integers(0, 40, n)
        d = rng.integers(0, 3, n).astype(float)   # few values: many ties
        kq, ks, kg = _nearest_per_group(q, s, d, g)
        expect = {}
        for i in range(n):   # by definition: smallest distance, then the pair listed first
            best = expect.get((q[i], g[i]))
            if best is None or d[i] < d[best]:
                expect[(q[i], g[i])] = i
        keys = sorted(expect)
        assert list(zip(kq, kg)) == keys
        assert list(ks) == [s[expect[k]] for k in keys]
