"""pairs.jsonl is untrusted input: paths stay inside the folder, pair ids are safe file names."""

import json

import numpy as np
import pytest

from i2pbench.manifest import ManifestError, read_pairs


def _row(**over):
    row = {"pair_id": "s-seq-01-i000000-c000025", "scene": "s", "split": "test",
           "image_file": "data/s/seq-01/color_000000.png", "depth_file": "data/s/seq-01/depth_000000.png",
           "cloud_file": "data/s/seq-01/cloud_bin_000025.npy", "cloud_to_image": np.eye(4).tolist(),
           "intrinsics": [[585, 0, 320], [0, 585, 240], [0, 0, 1]], "image_size": [480, 640], "overlap": 0.7}
    return row | over


def _write(folder, rows, raw_lines=()):
    folder.mkdir(parents=True, exist_ok=True)
    text = "".join(json.dumps(r) + "\n" for r in rows) + "".join(raw_lines)
    (folder / "pairs.jsonl").write_text(text)
    return folder


def test_good_manifest_reads(tmp_path):
    rows = read_pairs(_write(tmp_path / "ok", [_row(), _row(pair_id="s-seq-01-i000025-c000025")]))
    assert len(rows) == 2 and rows[0]["cloud_to_image"].shape == (4, 4)


@pytest.mark.parametrize("over, message", [
    ({"cloud_file": "../../etc/passwd"}, "leaves the prepared folder"),
    ({"image_file": "/etc/passwd"}, "absolute path"),
    ({"depth_file": "data/../../x.png"}, "leaves the prepared folder"),
    ({"pair_id": "../../outside"}, "safe file name"),
    ({"pair_id": "a/b"}, "safe file name"),
    ({"pair_id": ".hidden"}, "safe file name"),
    ({"cloud_to_image": [[float("nan")] * 4] * 4}, "finite 4x4"),
    ({"intrinsics": [[1, 2], [3, 4]]}, "finite 3x3"),
])
def test_bad_rows_are_refused_with_file_and_line(tmp_path, over, message):
    folder = _write(tmp_path / "bad", [_row(pair_id="s-seq-01-i000050-c000025"), _row(**over)])
    with pytest.raises(ManifestError, match=message) as info:
        read_pairs(folder)
    assert "pairs.jsonl:2" in str(info.value)


def test_links_out_of_the_folder_are_refused(tmp_path):
    folder = _write(tmp_path / "linked", [_row(cloud_file="data/escape/x.npy")])
    (folder / "data").mkdir()
    (folder / "data" / "escape").symlink_to(tmp_path)
    with pytest.raises(ManifestError, match="leaves the prepared folder"):
        read_pairs(folder)


def test_truncated_and_duplicate_lines_are_named(tmp_path):
    folder = _write(tmp_path / "trunc", [_row()], ['{"pair_id": "s-seq-01-i0000'])
    with pytest.raises(ManifestError, match=r"pairs.jsonl:2: not valid JSON"):
        read_pairs(folder)
    folder = _write(tmp_path / "dup", [_row(), _row()])
    with pytest.raises(ManifestError, match="repeats line 1"):
        read_pairs(folder)
    folder = _write(tmp_path / "missing", [{k: v for k, v in _row().items() if k != "cloud_file"}])
    with pytest.raises(ManifestError, match="missing field"):
        read_pairs(folder)
