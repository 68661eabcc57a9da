import numpy as np
import pytest
from helpers import fixture_sequence

from i2pbench.datasets import DatasetLayoutError, discover
from i2pbench.protocol import load_protocol


def _splits(sequences):
    return {(s.scene, s.sequence): sorted({v for v in s.split_of_frame.values() if v}) for s in sequences}


def test_format_fixture_is_read(format_fixture):
    seqs, notes = discover(format_fixture, load_protocol("7scenes"))
    assert len(seqs) == 1 and not notes
    s = seqs[0]
    assert (s.scene, s.sequence) == ("redkitchen", "seq-01")
    assert [f.index for f in s.frames] == [150, 160, 163, 170]
    assert all(f.color_file.name.endswith(".color.png") for f in s.frames)
    assert s.intrinsics.fx == 585 and s.intrinsics.cx == 320 and s.intrinsics.cy == 240
    assert set(s.split_of_frame.values()) == {"train"}  # redkitchen seq-01 is an official train sequence


def test_official_split_picks_up_added_sequences(tmp_path, format_fixture):
    for seq in ("seq-01", "seq-03", "seq-13", "seq-99"):
        fixture_sequence(format_fixture, tmp_path / "redkitchen" / seq, range(2))
    seqs, notes = discover(tmp_path, load_protocol("7scenes"))
    assert _splits(seqs) == {("redkitchen", "seq-01"): ["train"], ("redkitchen", "seq-03"): ["test"],
                             ("redkitchen", "seq-13"): ["val"]}  # 13 = last train sequence -> val carve-out
    assert notes and notes[0]["sequence"] == "seq-99" and "no split" in notes[0]["reason"]
    # the mini card keeps the official split for every sequence it does not override
    seqs, _ = discover(tmp_path, load_protocol("7scenes-mini"))
    assert _splits(seqs)[("redkitchen", "seq-03")] == ["test"]


def test_split_files_and_intrinsics_file_are_honoured(tmp_path, format_fixture):
    fixture_sequence(format_fixture, tmp_path / "kitchen2" / "seq-01", range(2))
    fixture_sequence(format_fixture, tmp_path / "kitchen2" / "seq-02", range(2))
    fixture_sequence(format_fixture, tmp_path / "kitchen2" / "seq-05", range(2))
    (tmp_path / "kitchen2" / "TrainSplit.txt").write_text("sequence1\r\nsequence2\r\n")
    (tmp_path / "kitchen2" / "TestSplit.txt").write_text("sequence5\n")
    (tmp_path / "kitchen2" / "camera-intrinsics.txt").write_text("500 0 310\n0 501 235\n0 0 1\n")
    seqs, _ = discover(tmp_path, load_protocol("synthetic"))  # a card with no scene list and no table
    assert _splits(seqs) == {("kitchen2", "seq-01"): ["train"], ("kitchen2", "seq-02"): ["val"],
                             ("kitchen2", "seq-05"): ["test"]}
    assert np.allclose(seqs[0].intrinsics.matrix, [[500, 0, 310], [0, 501, 235], [0, 0, 1]])


def test_mini_frame_ranges(tmp_path, format_fixture):
    fixture_sequence(format_fixture, tmp_path / "redkitchen" / "seq-01", [398, 399, 400, 401, 650])
    seqs, _ = discover(tmp_path, load_protocol("7scenes-mini"))
    assert seqs[0].split_of_frame == {398: "train", 399: "train", 400: "test", 401: "test", 650: None}


def test_layout_errors_name_what_was_expected(tmp_path):
    with pytest.raises(DatasetLayoutError, match="does not exist"):
        discover(tmp_path / "nowhere", load_protocol("7scenes"))
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "readme.txt").write_text("x")
    with pytest.raises(DatasetLayoutError, match=r"seq-XX/frame-XXXXXX"):
        discover(tmp_path, load_protocol("7scenes"))
    with pytest.raises(DatasetLayoutError, match="rgbd-scenes-v2-scene_XX"):
        discover(tmp_path, load_protocol("rgbdv2"))


def test_two_folders_with_one_sequence_number_keep_the_first(tmp_path, format_fixture):
    """seq-1 beside seq-01 is one sequence number twice: the second folder is left out and listed
    (it used to crash with KeyError and write every pair_id several times)."""
    fixture_sequence(format_fixture, tmp_path / "redkitchen" / "seq-01", range(2))
    fixture_sequence(format_fixture, tmp_path / "redkitchen" / "seq-1", range(3))
    seqs, notes = discover(tmp_path, load_protocol("7scenes"))
    assert [(s.scene, s.sequence, len(s.frames)) for s in seqs] == [("redkitchen", "seq-01", 2)]
    assert len(notes) == 1 and notes[0]["folder"].endswith("seq-1") and "same sequence number" in notes[0]["reason"]
