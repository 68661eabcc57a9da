"""The teacher's image backbone and image patch pyramid against the reference fixture (strict loading)."""

import numpy as np
import pytest
import torch
from i2pbench_matchers.matr.image_backbone import FeaturePyramid, ImageBackbone
from i2pbench_matchers.matr.layers import group_count


@pytest.fixture(scope="module")
def fix(matr_fixture):
    return matr_fixture


def sub_state(sd, prefix):
    return {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}


def test_group_rule_matches_the_fixture_table():
    # (C, groups) pairs listed in the fixture README
    assert [group_count(c) for c in (16, 32, 64, 128, 256, 512)] == [2, 4, 8, 16, 32, 32]


def test_image_backbone_equals_the_reference(fix):
    sd, inp, out = fix
    torch.manual_seed(0)
    model = ImageBackbone(1, 32, 32)
    model.load_state_dict(sub_state(sd, "img_backbone."), strict=True)
    with torch.no_grad():
        maps = [m[0] for m in model.eval()(torch.from_numpy(inp["image"])[None, None])]
    # tolerance: the fixture's own 1-vs-2-thread noise is up to 1.4e-6 on these maps
    assert torch.allclose(maps[3], torch.from_numpy(out["img_backbone_3"]), atol=1e-5, rtol=0)
    for lvl in (0, 1, 2):
        flat = maps[lvl].flatten(1).T.numpy()
        ref = out[f"img_backbone_{lvl}_samples"]
        assert np.abs(flat[out[f"img_backbone_{lvl}_sample_indices"]] - ref).max() < 1e-5


def test_image_pyramid_equals_the_reference(fix):
    sd, _, out = fix
    pyr = FeaturePyramid(64)
    pyr.load_state_dict(sub_state(sd, "img_pyramid."), strict=True)
    tokens = torch.from_numpy(out["tr_out_img"]).T.reshape(1, 64, 24, 32)
    with torch.no_grad():
        levels = pyr.eval()(tokens)
    cat = torch.cat([lv[0].flatten(1).T for lv in levels], 0)
    assert cat.shape == (1008, 64)
    assert torch.allclose(cat, torch.from_numpy(out["img_pyramid_cat"]), atol=1e-5, rtol=0)
