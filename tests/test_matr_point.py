"""The teacher's KPConv-FPN point backbone against the reference fixture (strict loading, stored pyramid)."""

import numpy as np
import pytest
import torch

from i2pbench.pyramid import build_pyramid
from i2pbench_matchers.matr.point_backbone import KERNEL_15, PointBackbone, kernel_points, knn_interpolate

from conftest import SHARED, need

FIX = SHARED / "fixtures" / "matr-reference"


@pytest.fixture(scope="module")
def fix():
    need(FIX / "state_dict.pt")
    sd = torch.load(FIX / "state_dict.pt", map_location="cpu")
    return sd.get("model", sd), np.load(FIX / "input.npz"), np.load(FIX / "outputs.npz")


def _tensor(x):
    x = np.asarray(x)
    return torch.from_numpy(x.astype(np.int64) if x.dtype == np.int32 else x)


def _model(sd):
    m = PointBackbone(1, 32, 32, 15, 0.0625, 0.05)
    m.load_state_dict({k[len("pcd_backbone."):]: v for k, v in sd.items() if k.startswith("pcd_backbone.")}, strict=True)
    return m.eval()


def _check(out, ref, tol=1e-5):
    # tolerance: the fixture's own 1-vs-2-thread noise reaches 6.2e-6 on these maps
    assert (out[3] - _tensor(ref["pcd_backbone_3"])).abs().max() < tol
    for lvl in (0, 1, 2):
        rows = ref[f"pcd_backbone_{lvl}_sample_rows"]
        assert (out[lvl][rows] - _tensor(ref[f"pcd_backbone_{lvl}_samples"])).abs().max() < tol


def test_point_backbone_equals_the_reference(fix):
    sd, inp, out = fix
    p = [_tensor(out[f"gp_points_{i}"]) for i in range(4)]
    nb = [_tensor(out[f"gp_neighbors_{i}"]) for i in range(4)]
    sub = [_tensor(out[f"gp_subsampling_{i}"]) for i in range(3)]
    up = [_tensor(out[f"gp_upsampling_{i}"]) for i in range(3)]
    with torch.no_grad():
        _check(_model(sd)(_tensor(inp["feats"]), p, nb, sub, up), out)


def test_point_backbone_with_our_own_neighbour_tables(fix):
    """Our pyramid's tables (same sets, some rows in another order) give the same features."""
    sd, inp, out = fix
    levels = [out[f"gp_points_{i}"] for i in range(4)]
    gp = build_pyramid(inp["points"], inp["neighbor_limits"].tolist(), levels=levels)
    with torch.no_grad():
        res = _model(sd)(_tensor(inp["feats"]), [_tensor(x) for x in levels], [_tensor(x) for x in gp.neighbors],
                         [_tensor(x) for x in gp.subsampling], [_tensor(x) for x in gp.upsampling])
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
