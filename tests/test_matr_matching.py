"""Coarse and fine matching against the reference fixture (README sections 4.6 and 4.8)."""

import torch
from conftest import as_tensor as _t
from i2pbench_matchers.matr.matching import coarse_matching, fine_matching, image_patch_pixels
from i2pbench_matchers.matr.model import MATR, PRESETS

from i2pbench.patches import point_patches


def test_coarse_matching_equals_the_reference(matr_fixture):
    out = matr_fixture[2]
    i, p, s = coarse_matching(_t(out["img_feats_c"]), _t(out["pcd_feats_c"]), _t(out["img_node_masks"]),
                              _t(out["pcd_node_masks"]), k=5, threshold=0.85, num_correspondences=96)
    # no pair reaches 0.85 here, so this exercises the fall-back to the 96 closest mutual pairs
    assert torch.equal(i, _t(out["img_node_corr_indices"])) and torch.equal(p, _t(out["pcd_node_corr_indices"]))
    assert (s - _t(out["node_corr_scores"])).abs().max() < 1e-6


def test_image_patch_pixels_layout():
    pix = image_patch_pixels(480, 640, (24, 32))
    assert [x.shape for x in pix] == [(768, 100), (192, 400), (48, 1600)]
    assert pix[0][33, :3].tolist() == [20 * 640 + 20, 20 * 640 + 22, 20 * 640 + 24]  # node r*32+c = 1*32+1


def test_fine_matching_equals_the_reference(matr_fixture):
    sd, inp, out = matr_fixture
    model = MATR(PRESETS["fixture"])
    model.load_state_dict(sd, strict=True)
    with torch.no_grad():
        f = model.eval().encode(_t(inp["image"]), _t(inp["feats"]), [_t(out[f"gp_points_{i}"]) for i in range(4)],
                                [_t(out[f"gp_neighbors_{i}"]) for i in range(4)],
                                [_t(out[f"gp_subsampling_{i}"]) for i in range(3)],
                                [_t(out[f"gp_upsampling_{i}"]) for i in range(3)])
    pp = point_patches(inp["points"], out["gp_points_3"])  # our partition equals the reference's
    args = (f["img_feats_f"], f["pcd_feats_f"], _t(out["img_node_corr_indices"]), _t(out["pcd_node_corr_indices"]),
            _t(out["img_node_corr_levels"]), [0, 768, 960], image_patch_pixels(480, 640, (24, 32)),
            _t(pp.knn_indices), _t(pp.knn_mask))
    with torch.no_grad():
        img_idx, pcd_idx, scores = fine_matching(*args, k=2, threshold=0.5)      # the fixture's second evaluation
        assert torch.equal(img_idx, _t(out["fine_low_img_corr_indices"]))
        assert torch.equal(pcd_idx, _t(out["fine_low_pcd_corr_indices"]))
        assert (scores - _t(out["fine_low_corr_scores"])).abs().max() < 1e-5
        assert len(fine_matching(*args, k=2, threshold=0.75)[0]) == 0              # the reference value: empty
