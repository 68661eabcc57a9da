import numpy as np
import pytest

from i2pbench.files import FrameError, depth_to_metres, read_color, read_depth_raw, read_pose


def test_pose_with_tabs_and_crlf(format_fixture):
    path = format_fixture / "redkitchen/seq-01/frame-000150.pose.txt"
    raw = path.read_bytes()
    assert b"\r\n" in raw and b"\t" in raw  # the fixture really is in the official byte format
    pose = read_pose(path)
    assert pose.shape == (4, 4) and np.allclose(pose[3], [0, 0, 0, 1])
    assert np.abs(pose[:3, :3].T @ pose[:3, :3] - np.eye(3)).max() < 1e-3


def test_depth_65535_and_far_pixels_are_invalid(format_fixture):
    raw = read_depth_raw(format_fixture / "redkitchen/seq-01/frame-000163.depth.png")
    assert raw.dtype == np.uint16 and (raw == 65535).any()
    z = depth_to_metres(raw)
    assert np.all(z[raw == 65535] == 0) and np.all(z[raw == 0] == 0)
    assert z.max() <= 6.0
    hand = np.array([[0, 65535, 1500, 6001, 6000]], np.uint16)
    assert depth_to_metres(hand).tolist() == [[0.0, 0.0, 1.5, 0.0, 6.0]]


def test_bad_poses(tmp_path):
    (tmp_path / "nan.txt").write_text("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (tmp_path / "scaled.txt").write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (tmp_path / "short.txt").write_text("1 0 0 0\n0 1 0 0\n")
    (tmp_path / "text.txt").write_text("hello\n")
    for name in ("nan.txt", "scaled.txt", "short.txt", "text.txt"):
        with pytest.raises(FrameError) as exc:
            read_pose(tmp_path / name)
        assert exc.value.reason == "bad_pose" and name in exc.value.file
    with pytest.raises(FrameError) as exc:
        read_pose(tmp_path / "absent.txt")
    assert exc.value.reason == "missing_pose"


def test_truncated_images_are_rejected(tmp_path, format_fixture, redkitchen):
    png = (format_fixture / "redkitchen/seq-01/frame-000150.color.png").read_bytes()
    jpg = (redkitchen / "redkitchen/seq-01/frame-000000.color.jpg").read_bytes()
    dep = (format_fixture / "redkitchen/seq-01/frame-000150.depth.png").read_bytes()
    (tmp_path / "c.png").write_bytes(png[: len(png) // 2])
    (tmp_path / "c.jpg").write_bytes(jpg[: len(jpg) // 2])
    (tmp_path / "d.png").write_bytes(dep[: len(dep) // 3])
    (tmp_path / "junk.png").write_bytes(b"not an image")
    assert read_color(format_fixture / "redkitchen/seq-01/frame-000150.color.png").shape == (480, 640, 3)
    assert read_color(redkitchen / "redkitchen/seq-01/frame-000000.color.jpg").shape == (480, 640, 3)
    for name in ("c.png", "c.jpg", "junk.png"):
        with pytest.raises(FrameError) as exc:
            read_color(tmp_path / name)
        assert exc.value.reason == "unreadable_color"
    with pytest.raises(FrameError) as exc:
        read_depth_raw(tmp_path / "d.png")
    assert exc.value.reason == "unreadable_depth"
    with pytest.raises(FrameError) as exc:  # an 8-bit colour PNG is not a depth map
        read_depth_raw(format_fixture / "redkitchen/seq-01/frame-000150.color.png")
    assert exc.value.reason == "unreadable_depth"


def test_jpeg_with_a_corrupt_middle_is_rejected(tmp_path, redkitchen):
    """The end marker is intact, so only libjpeg's warning tells: refused, not half-garbage."""
    jpg = bytearray((redkitchen / "redkitchen/seq-01/frame-000000.color.jpg").read_bytes())
    n = len(jpg)
    jpg[n // 2: n // 2 + 2000] = b"\x55" * 2000
    (tmp_path / "mid.jpg").write_bytes(bytes(jpg))
    with pytest.raises(FrameError) as exc:
        read_color(tmp_path / "mid.jpg")
    assert exc.value.reason == "unreadable_color" and "corrupt JPEG" in exc.value.detail
