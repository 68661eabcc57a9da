"""The graph pyramid and the neighbour-limit calibration against the reference fixture (README section 3)."""

import numpy as np
import pytest
from i2pbench_matchers.matr.pyramid import build_pyramid, calibrate_neighbor_limits, radius_neighbors


@pytest.fixture(scope="module")
def fix(matr_fixture):
    return matr_fixture[1], matr_fixture[2]


def test_neighbour_limits_calibrate_to_the_reference(fix):
    inp, _ = fix
    assert calibrate_neighbor_limits([inp["points"]]) == inp["neighbor_limits"].tolist() == [43, 49, 45, 43]


def test_neighbour_tables_equal_the_reference(fix):
    inp, out = fix
    levels = [out[f"gp_points_{i}"] for i in range(4)]  # the reference's level order cannot be reproduced
    gp = build_pyramid(inp["points"], inp["neighbor_limits"].tolist(), levels=levels)

    def same_sets(a, b):
        return np.array_equal(np.sort(a, 1), np.sort(b.astype(np.int64), 1))

    for i in range(4):
        assert np.array_equal(gp.neighbors[i], out[f"gp_neighbors_{i}"])  # identical, order included
    for i in range(3):
        # identical sets per row; near-equal distances may come in another order (KPConv and the
        # pooling are order-invariant, the decoder weights each neighbour by its own distance)
        assert same_sets(gp.subsampling[i], out[f"gp_subsampling_{i}"])
        assert same_sets(gp.upsampling[i], out[f"gp_upsampling_{i}"])
        assert (gp.subsampling[i] != out[f"gp_subsampling_{i}"]).any(1).mean() < 0.02


def test_radius_neighbours_by_hand():
    pts = np.array([[0, 0, 0], [0.05, 0, 0], [0.2, 0, 0], [0.01, 0, 0]], np.float32)
    nb = radius_neighbors(pts[:1], pts, 0.06, 3)
    assert nb.tolist() == [[0, 3, 1]]
    nb = radius_neighbors(pts[2:3], pts, 0.06, 3)
    assert nb.tolist() == [[2, 4, 4]]  # padding = number of supports
