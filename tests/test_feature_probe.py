"""The frozen-feature probe (matchers/matr/feature_probe.py): its ground truth and its scores."""

import numpy as np
import pytest
import torch
from i2pbench_matchers.matr.feature_probe import CELL, Frame, cell_correspondences, load_disk, probe_pair

K = (292.5, 159.75, 119.75)   # 585 px at 640x480, scaled to 240x320


def _plane_frame(z: float, cam_to_world: np.ndarray) -> Frame:
    return Frame(np.zeros((240, 320, 3), np.uint8), np.full((240, 320), z, np.float32), cam_to_world)


def test_cell_ground_truth_follows_the_camera_and_drops_occluded_and_outside_cells():
    a = _plane_frame(2.0, np.eye(4))
    moved = np.eye(4)
    moved[0, 3] = 0.1                                    # camera b 10 cm to the right
    b = _plane_frame(2.0, moved)
    cells, xy = cell_correspondences(a, b, K)
    gw = 320 // CELL
    u = (cells % gw) * CELL + CELL // 2
    assert np.allclose(xy[:, 0], u - K[0] * 0.1 / 2.0)   # x_b = x_a - fx t / z
    assert len(cells) < (240 // CELL) * gw               # the cells that leave the image are dropped
    b.depth_m[:] = 1.0                                   # something 1 m in front of b's view: occluded
    assert len(cell_correspondences(a, b, K)[0]) == 0


def test_probe_scores_one_for_the_same_maps_and_chance_for_unrelated_ones():
    g = torch.Generator().manual_seed(0)
    coarse = torch.nn.functional.normalize(torch.randn(16, 30, 40, generator=g), dim=0)
    fine = torch.nn.functional.normalize(torch.randn(8, 240, 320, generator=g), dim=0)
    a = _plane_frame(2.0, np.eye(4))
    cells, xy = cell_correspondences(a, a, K)
    same = probe_pair(coarse, fine, coarse, fine, cells, xy)
    assert same["coarse"] == 1.0 and same["fine"] == 1.0 and same["cells"] == 1200
    other = probe_pair(coarse, fine, torch.nn.functional.normalize(torch.randn(16, 30, 40, generator=g), dim=0),
                       torch.nn.functional.normalize(torch.randn(8, 240, 320, generator=g), dim=0), cells, xy)
    assert other["coarse"] < 0.05 and other["fine"] < 0.1


def test_disk_weights_are_checked_before_they_load(tmp_path, monkeypatch):
    bad = tmp_path / "disk-depth-save.pth"
    bad.write_bytes(b"not the weights")
    monkeypatch.setenv("I2PBENCH_DISK_WEIGHTS", str(bad))
    with pytest.raises(ValueError, match="sha256"):
        load_disk()
