"""The synthetic benchmark: rendered in the 7-Scenes layout, prepared by the same adapter."""


import dataclasses

import numpy as np
import pytest

from i2pbench.datasets.synthetic import (
    RenderedConfigMismatch,
    SyntheticConfig,
    render_dataset,
    render_frame,
    room_parts,
    trajectory,
)
from i2pbench.files import read_depth_raw, read_pose
from i2pbench.manifest import read_pairs

TINY = SyntheticConfig(scenes=1, sequences_per_scene=2, frames_per_sequence=50, seed=3)


@pytest.fixture(scope="module")
def tiny(tiny_synthetic):
    return tiny_synthetic


def test_render_writes_the_7scenes_layout(tiny):
    root, stats, _ = tiny
    assert stats["frames"] == stats["rendered"] == 100
    scene = root / "raw" / "room00"
    assert (scene / "TrainSplit.txt").read_text() == "sequence1\n"
    assert (scene / "TestSplit.txt").read_text() == "sequence2\n"
    assert not (scene / "camera-intrinsics.txt").exists()  # like the official release: defaults apply
    seq = scene / "seq-01"
    assert len(list(seq.glob("frame-*.color.png"))) == 50 == len(list(seq.glob("frame-*.pose.txt")))
    depth = read_depth_raw(seq / "frame-000010.depth.png")
    assert depth.dtype == np.uint16 and depth.shape == (480, 640)
    valid = (depth > 0) & (depth < 65535)
    assert 0.9 < valid.mean() < 0.9999 and (depth == 65535).any()  # holes, but mostly valid
    assert 300 < np.median(depth[valid]) < 6000
    pose = read_pose(seq / "frame-000010.pose.txt")
    assert np.isfinite(pose).all()


def test_render_is_deterministic_and_resumable(tiny, tmp_path):
    root, _, _ = tiny
    parts, room = room_parts(TINY.seed, 0)
    pose = trajectory(TINY.seed, 0, 1, TINY.frames_per_sequence, room)[7]
    c1, d1 = render_frame(TINY, 0, 1, 7, pose)
    c2, d2 = render_frame(TINY, 0, 1, 7, pose)
    assert np.array_equal(c1, c2) and np.array_equal(d1, d2)
    assert np.array_equal(d1, read_depth_raw(root / "raw/room00/seq-01/frame-000007.depth.png"))
    again = render_dataset(root / "raw", TINY, workers=1)
    assert again["rendered"] == 0  # nothing redone
    with pytest.raises(RenderedConfigMismatch, match="rendered with other settings") as exc:
        render_dataset(root / "raw", dataclasses.replace(TINY, scenes=2, detail=1.0), workers=1)
    # the message names what differs, and only that
    assert "scenes: 1 there, 2 asked" in str(exc.value) and "detail: 0.0 there, 1.0 asked" in str(exc.value)
    assert "seed" not in str(exc.value)


def test_depth_and_poses_are_consistent(tiny):
    """Frame 10's depth moved into frame 20 by the poses agrees with frame 20's depth (Kinect noise only)."""
    from i2pbench.files import depth_to_metres
    from i2pbench.geometry import backproject_depth, invert_rigid, project_points, transform_points
    from i2pbench.types import Intrinsics

    root, _, _ = tiny
    seq = root / "raw/room00/seq-01"
    k = Intrinsics(585.0, 585.0, 320.0, 240.0)
    da = depth_to_metres(read_depth_raw(seq / "frame-000010.depth.png"))
    db = depth_to_metres(read_depth_raw(seq / "frame-000020.depth.png"))
    b_from_a = invert_rigid(read_pose(seq / "frame-000020.pose.txt")) @ read_pose(seq / "frame-000010.pose.txt")
    pts, _ = backproject_depth(da, k, stride=2)
    cam = transform_points(b_from_a, pts.astype(np.float64))
    px, front = project_points(cam, k)
    x, y = np.round(px[:, 0]).astype(int), np.round(px[:, 1]).astype(int)
    ok = front & (x >= 0) & (x < 640) & (y >= 0) & (y < 480)
    zb = db[y[ok], x[ok]]
    seen = zb > 0
    agree = np.abs(zb[seen] - cam[ok][seen, 2]) < 0.05
    assert ok.mean() > 0.5 and agree.mean() > 0.9, (ok.mean(), agree.mean())


def test_prepared_synthetic_has_real_pairs(tiny):
    root, _, res = tiny
    rows = read_pairs(res.out)
    assert rows and {r["split"] for r in rows} == {"train", "test"}
    assert all(r["overlap"] >= 0.5 for r in rows)
    # an image/fragment pair from different windows exists: real pairing, not only own windows
    assert any(r["image_frame"] != r["cloud_frame"] for r in rows)


def test_misregistration_offsets_colour(tmp_path):
    cfg = SyntheticConfig(scenes=1, sequences_per_scene=1, frames_per_sequence=2, seed=3, misregistration=True)
    _, room = room_parts(cfg.seed, 0)
    pose = trajectory(cfg.seed, 0, 1, 2, room)[0]
    c_off, d_off = render_frame(cfg, 0, 1, 0, pose)
    c_reg, d_reg = render_frame(TINY, 0, 1, 0, pose) if TINY.seed == cfg.seed else (None, None)
    assert np.array_equal(d_off, d_reg)  # depth unchanged
    assert np.abs(c_off.astype(int) - c_reg.astype(int)).mean() > 5  # colour moved


def test_fine_detail_adds_high_frequency_texture_and_unseen_rooms_are_test_only(tmp_path):
    """``detail`` (synthetic-train) changes only the colour, and adds fine structure; ``test_scenes``
    makes the last rooms test-only."""
    import dataclasses

    import cv2

    parts, room = room_parts(TINY.seed, 0)
    pose = trajectory(TINY.seed, 0, 1, TINY.frames_per_sequence, room)[20]
    flat, d0 = render_frame(TINY, 0, 1, 20, pose)
    rich, d1 = render_frame(dataclasses.replace(TINY, detail=1.0), 0, 1, 20, pose)
    assert np.array_equal(d0, d1) and not np.array_equal(flat, rich)      # geometry untouched
    def fine(img):   # energy of the 3x3 Laplacian: high-frequency content of the gray image
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
        return float(np.abs(cv2.Laplacian(g, cv2.CV_32F)).mean())
    assert fine(rich) > 1.3 * fine(flat)
    with pytest.raises(ValueError, match="detail"):
        SyntheticConfig(detail=2.0)
    cfg = SyntheticConfig(scenes=2, sequences_per_scene=2, frames_per_sequence=2, seed=3, test_scenes=1)
    render_dataset(tmp_path / "raw", cfg, workers=1)
    assert (tmp_path / "raw/room00/TrainSplit.txt").read_text() == "sequence1\n"
    assert (tmp_path / "raw/room01/TrainSplit.txt").read_text() == ""
    assert (tmp_path / "raw/room01/TestSplit.txt").read_text() == "sequence1\nsequence2\n"


def test_training_card_loads_with_its_options():
    from i2pbench.protocol import load_protocol

    card = load_protocol("synthetic-train")
    cfg = SyntheticConfig.from_protocol(card)
    assert cfg.detail == 1.0 and cfg.test_scenes == 2 and cfg.scenes == 16 and cfg.seed == 1
    assert card.pairs.train_query_stride == 3 and cfg.frames_per_sequence == 75


def _value_noise_per_corner(p, seed):
    """The lattice noise evaluated corner by corner, as first written (the fast one must equal it)."""
    from i2pbench.datasets.synthetic import _hash01

    f = np.floor(p)
    i = f.astype(np.int64)
    t = p - f
    t = t * t * (3 - 2 * t)
    out = np.zeros(len(p))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                wgt = (t[:, 0] if dx else 1 - t[:, 0]) * (t[:, 1] if dy else 1 - t[:, 1]) * (t[:, 2] if dz else 1 - t[:, 2])
                out += wgt * _hash01(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
    return out


def test_value_noise_is_bit_for_bit_the_per_corner_evaluation():
    """The renders of a card version must not change with a speed-up: exact equality, not closeness,
    over negative and positive coordinates, lattice points and the seeds the textures use."""
    from i2pbench.datasets.synthetic import _value_noise

    rng = np.random.default_rng(3)
    p = np.concatenate([rng.uniform(-300, 300, (20000, 3)), np.round(rng.uniform(-5, 5, (500, 3))),
                        rng.uniform(-1e4, 1e4, (2000, 3))])
    for seed in (0, 11, 99_999, 100_014):
        assert np.array_equal(_value_noise(p, seed), _value_noise_per_corner(p, seed))
