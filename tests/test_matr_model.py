"""The assembled teacher: reference state dicts load strictly, features equal the fixture."""

import torch
from conftest import MATR_FIXTURE as FIX
from conftest import as_tensor as _tensor
from conftest import need
from i2pbench_matchers.matr.model import MATR, PRESETS


def test_paper_preset_has_the_reference_keys_and_shapes():
    keys = need(FIX / "full_size_state_dict_keys.txt").read_text().split("\n")
    want = {}
    for line in keys:
        if line.strip():
            name, shape = line.split()[:2]
            want[name] = [int(v) for v in shape.strip("[]").split(",") if v]
    have = {k: list(v.shape) for k, v in MATR(PRESETS["paper"]).state_dict().items()}
    assert have == want
    n = sum(p.numel() for p in MATR(PRESETS["paper"]).parameters())
    assert 30e6 < n < 32e6  # "about 31 M" (118.6 MB fp32 in the TeaMatch paper)


def test_fixture_model_features_equal_the_reference(matr_fixture):
    sd, inp, out = matr_fixture
    model = MATR(PRESETS["fixture"])
    model.load_state_dict(sd, strict=True)
    with torch.no_grad():
        f = model.eval().encode(_tensor(inp["image"]), _tensor(inp["feats"]),
                                [_tensor(out[f"gp_points_{i}"]) for i in range(4)],
                                [_tensor(out[f"gp_neighbors_{i}"]) for i in range(4)],
                                [_tensor(out[f"gp_subsampling_{i}"]) for i in range(3)],
                                [_tensor(out[f"gp_upsampling_{i}"]) for i in range(3)])
    assert (f["img_feats_c"] - _tensor(out["img_feats_c"])).abs().max() < 1e-5
    assert (f["pcd_feats_c"] - _tensor(out["pcd_feats_c"])).abs().max() < 1e-5
    assert (f["img_pyramid_cat"] - _tensor(out["img_pyramid_cat"])).abs().max() < 1e-5
    # fine features at the matched pixels/points of the fixture's low-threshold evaluation
    img_idx, pcd_idx = out["fine_low_img_corr_indices"], out["fine_low_pcd_corr_indices"]
    assert (f["img_feats_f"][img_idx] - _tensor(out["fine_low_img_corr_feats"])).abs().max() < 1e-5
    assert (f["pcd_feats_f"][pcd_idx] - _tensor(out["fine_low_pcd_corr_feats"])).abs().max() < 1e-5
