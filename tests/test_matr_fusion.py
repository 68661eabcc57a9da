"""The teacher's fusion transformer against the reference fixture (strict loading, every block)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from i2pbench_matchers.matr.fusion import CrossModalFusionModule, fourier_embedding


@pytest.fixture(scope="module")
def fix(matr_fixture):
    return matr_fixture[0], matr_fixture[2]


def t(x):
    return torch.from_numpy(np.asarray(x))[None]


def test_fourier_embedding_layout_by_hand():
    e = fourier_embedding(torch.tensor([[0.5, 2.0]]), length=2)
    want = [0.5, 2.0, np.sin(0.5), np.sin(2.0), np.cos(0.5), np.cos(2.0),
            np.sin(1.0), np.sin(4.0), np.cos(1.0), np.cos(4.0)]
    assert torch.allclose(e[0], torch.tensor(want, dtype=torch.float32), atol=1e-6)


def test_image_token_inputs(fix):
    _, out = fix
    coarse = t(out["img_backbone_3"])
    tokens = F.interpolate(coarse, size=(24, 32), mode="bilinear", align_corners=True)[0].flatten(1).T
    assert torch.allclose(tokens, torch.from_numpy(out["tr_in_img_feats"]), atol=1e-6)
    h, w = torch.meshgrid(torch.linspace(0, 1, 24), torch.linspace(0, 1, 32), indexing="ij")
    assert torch.allclose(torch.stack([h, w], -1).reshape(-1, 2), torch.from_numpy(out["tr_in_img_pixels"]))


def test_fusion_equals_the_reference(fix):
    sd, out = fix
    m = CrossModalFusionModule(128, 512, 64, 64, 4)
    m.load_state_dict({k[len("transformer."):]: v for k, v in sd.items() if k.startswith("transformer.")}, strict=True)
    args = (t(out["tr_in_img_feats"]), t(out["tr_in_img_pixels"]), t(out["pcd_backbone_3"]), t(out["gp_points_3"]))
    with torch.no_grad():
        img0, pcd0 = m.eval().tokens(*args)
        img, pcd, blocks = m(*args, return_blocks=True)
    tol = dict(atol=1e-5, rtol=0)  # the fixture's own 1-vs-2-thread noise is up to 3.2e-6 here
    assert torch.allclose(img0[0], torch.from_numpy(out["tr_tokens0_img"]), **tol)
    assert torch.allclose(pcd0[0], torch.from_numpy(out["tr_tokens0_pcd"]), **tol)
    for k, (bi, bp) in enumerate(blocks):
        assert torch.allclose(bi[0][out["tr_block_img_rows"]], torch.from_numpy(out["tr_blocks_img"][k]), **tol)
        assert torch.allclose(bp[0][out["tr_block_pcd_rows"]], torch.from_numpy(out["tr_blocks_pcd"][k]), **tol)
    assert torch.allclose(img[0], torch.from_numpy(out["tr_out_img"]), **tol)
    assert torch.allclose(pcd[0], torch.from_numpy(out["tr_out_pcd"]), **tol)
