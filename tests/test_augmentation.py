"""The query view's geometric jitter keeps the ground truth exact (the cloud projects onto the warped
depth through the new intrinsics and pose), draws nothing when off, and reaches training samples."""

import numpy as np
import pytest
from i2pbench_matchers.matr.inputs import view_jitter
from scenes import box_scene, known_transform

from i2pbench.geometry import transform_points


def _depth_residuals(depth, intr, cam_from_cloud, cloud):
    """|depth at the projected pixel - point depth| (m) of the cloud points that land on valid depth."""
    cam = transform_points(cam_from_cloud, cloud.astype(np.float64))
    col = np.round(intr.fx * cam[:, 0] / cam[:, 2] + intr.cx).astype(int)
    row = np.round(intr.fy * cam[:, 1] / cam[:, 2] + intr.cy).astype(int)
    h, w = depth.shape
    inside = (cam[:, 2] > 0) & (row >= 0) & (row < h) & (col >= 0) & (col < w)
    d = depth[row[inside], col[inside]]
    return np.abs(d[d > 0] - cam[inside, 2][d > 0]), inside.mean()


def test_jittered_view_keeps_the_ground_truth_exact():
    pair, target, _ = box_scene(known_transform())
    rng = np.random.default_rng(3)
    rgb, depth, intr, cam = view_jitter(pair.image, target.depth, pair.intrinsics, target.cam_from_cloud, rng,
                                        rotate_deg=30.0, zoom=0.4)
    assert rgb.shape == pair.image.shape and depth.shape == target.depth.shape and rgb.dtype == np.uint8
    assert not np.allclose(cam, target.cam_from_cloud) and intr.fx > pair.intrinsics.fx
    before, _ = _depth_residuals(target.depth, pair.intrinsics, target.cam_from_cloud, pair.points)
    after, seen = _depth_residuals(depth, intr, cam, pair.points)
    assert 0.2 < seen < 1.0                       # zoomed in: part of the cloud leaves the frame
    assert np.median(after) < 1e-3 and np.mean(after < 0.02) > 0.97, (np.median(after), np.mean(after < 0.02))
    assert np.median(before) < 1e-3
    # a wrong pose (the rotation left out) would not fit
    wrong, _ = _depth_residuals(depth, intr, target.cam_from_cloud, pair.points)
    assert np.mean(wrong < 0.02) < 0.9


def test_no_jitter_draws_nothing_and_returns_the_inputs():
    pair, target, _ = box_scene()
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    out = view_jitter(pair.image, target.depth, pair.intrinsics, target.cam_from_cloud, rng)
    assert out[0] is pair.image and out[1] is target.depth and rng.bit_generator.state == state


def test_samples_with_geometric_augmentation_have_ground_truth(tiny_synthetic):
    from i2pbench_matchers.matr.train_teacher import TeacherTask

    data = tiny_synthetic[0] / "out"
    task = TeacherTask(data, "cpu", {"rotate_deg": 20, "zoom": 0.3, "occlusion": 0.4, "max_points_train": 3000})
    task.load_state(task.prepare_state())
    plain = TeacherTask(data, "cpu", {"max_points_train": 3000})
    plain.load_state(task.prepare_state())
    a = task.sample(0, seed=4)
    assert len(a["gt"]["pcd_corr"]) > 100
    kept = [len(task.sample(0, seed=k)["points"][0]) / len(plain.sample(0, seed=k)["points"][0]) for k in range(6)]
    assert all(r < 1 for r in kept) and 0.65 < np.mean(kept) < 0.95     # removed ratio U(0, 0.4): mean 0.2
    assert task.config()["sample"] == {"photometric": 0.0, "rotate_deg": 20.0, "zoom": 0.3, "occlusion": 0.4}
    for bad in ({"rotate_deg": -1}, {"zoom": 2}, {"occlusion": 0.95}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TeacherTask(data, "cpu", bad)
