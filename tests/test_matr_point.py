"""The teacher's KPConv-FPN point backbone against the reference fixture (strict loading, stored pyramid)."""

import pytest
import torch
from conftest import as_tensor
from i2pbench_matchers.matr.point_backbone import KERNEL_15, PointBackbone, kernel_points, knn_interpolate
from i2pbench_matchers.matr.pyramid import build_pyramid


@pytest.fixture(scope="module")
def fix(matr_fixture):
    return matr_fixture


def _model(sd):
    m = PointBackbone(1, 32, 32, 15, 0.0625, 0.05)
    m.load_state_dict({k[len("pcd_backbone."):]: v for k, v in sd.items() if k.startswith("pcd_backbone.")}, strict=True)
    return m.eval()


def _check(out, ref, tol=1e-5):
    # tolerance: the fixture's own 1-vs-2-thread noise reaches 6.2e-6 on these maps
    assert (out[3] - as_tensor(ref["pcd_backbone_3"])).abs().max() < tol
    for lvl in (0, 1, 2):
        rows = ref[f"pcd_backbone_{lvl}_sample_rows"]
        assert (out[lvl][rows] - as_tensor(ref[f"pcd_backbone_{lvl}_samples"])).abs().max() < tol


def test_point_backbone_equals_the_reference(fix):
    sd, inp, out = fix
    p = [as_tensor(out[f"gp_points_{i}"]) for i in range(4)]
    nb = [as_tensor(out[f"gp_neighbors_{i}"]) for i in range(4)]
    sub = [as_tensor(out[f"gp_subsampling_{i}"]) for i in range(3)]
    up = [as_tensor(out[f"gp_upsampling_{i}"]) for i in range(3)]
    with torch.no_grad():
        _check(_model(sd)(as_tensor(inp["feats"]), p, nb, sub, up), out)


def test_point_backbone_with_our_own_neighbour_tables(fix):
    """Our pyramid's tables (same sets, some rows in another order) give the same features."""
    sd, inp, out = fix
    levels = [out[f"gp_points_{i}"] for i in range(4)]
    gp = build_pyramid(inp["points"], inp["neighbor_limits"].tolist(), levels=levels)
    with torch.no_grad():
        res = _model(sd)(as_tensor(inp["feats"]), [as_tensor(x) for x in levels], [as_tensor(x) for x in gp.neighbors],
                         [as_tensor(x) for x in gp.subsampling], [as_tensor(x) for x in gp.upsampling])
    _check(res, out)


def test_kernel_points_and_interpolation_by_hand():
    g = torch.Generator().manual_seed(0)
    k = kernel_points(0.1, g)
    assert k.shape == (15, 3) and torch.all(k[0] == 0)
    base = torch.tensor(KERNEL_15)
    assert torch.allclose(k.norm(dim=1), base.norm(dim=1) * 0.1, atol=0.01 * 0.1 * 4)
    s = torch.tensor([[0.0, 0, 0], [1.0, 0, 0]])
    f = torch.tensor([[0.0], [10.0]])
    q = torch.tensor([[0.25, 0, 0]])
    val = knn_interpolate(q, s, f, torch.tensor([[0, 1, 2]]))  # column 2 is padding
    w0, w1 = 1 / (0.0625 + 1e-8), 1 / (0.5625 + 1e-8)
    assert torch.allclose(val, torch.tensor([[10.0 * w1 / (w0 + w1 + 1e-8)]]))
