"""The generic ``rgbd`` card: sequences under any names, depth in any unit, splits from the card."""

import shutil

import cv2
import numpy as np
import pytest
import tomllib
from conftest import REDKITCHEN, need

from i2pbench.datasets import discover
from i2pbench.prepare import prepare
from i2pbench.protocol import Protocol, load_protocol


def _card(name: str, **split) -> Protocol:
    base = load_protocol(name)
    data = tomllib.loads(base.source_text)
    data["split"] = split
    if name == "rgbd":
        data["dataset"]["depth_scale"] = 4000.0
    return Protocol(base.name, base.version, data, base.source_text)


def _copy_frames(src, dst, frames, depth_factor=1):
    dst.mkdir(parents=True, exist_ok=True)
    for i in frames:
        stem = f"frame-{i:06d}"
        shutil.copyfile(src / f"{stem}.color.jpg", dst / f"{stem}.color.jpg")
        shutil.copyfile(src / f"{stem}.pose.txt", dst / f"{stem}.pose.txt")
        if depth_factor == 1:
            shutil.copyfile(src / f"{stem}.depth.png", dst / f"{stem}.depth.png")
        else:
            d = cv2.imread(str(src / f"{stem}.depth.png"), cv2.IMREAD_UNCHANGED)
            invalid = (d == 0) | (d == 65535)
            scaled = np.clip(d.astype(np.int64) * depth_factor, 1, 65534).astype(np.uint16)
            scaled[invalid] = d[invalid]
            cv2.imwrite(str(dst / f"{stem}.depth.png"), scaled)


def test_generic_card_gives_the_7scenes_pairs_under_other_names(tmp_path):
    """Frames 0-99 of the shared sequence as myflat/scan_a with depth in quarter millimetres
    (scale 4000) give exactly the 7-Scenes card's pairs on the same frames, up to names."""
    src = need(REDKITCHEN) / "redkitchen" / "seq-01"
    _copy_frames(src, tmp_path / "ref" / "redkitchen" / "seq-01", range(100))
    _copy_frames(src, tmp_path / "mine" / "myflat" / "scan_a", range(100), depth_factor=4)
    ref = prepare(tmp_path / "ref", tmp_path / "ref_out", load_protocol("7scenes"), workers=1, show_progress=False)
    mine = prepare(tmp_path / "mine", tmp_path / "mine_out", _card("rgbd", rule="lists", train=["myflat"]),
                   workers=1, show_progress=False)
    rename = lambda pid: pid.replace("redkitchen-seq-01", "myflat-scan_a")  # noqa: E731
    a = {rename(r["pair_id"]): r for r in ref.pairs}
    b = {r["pair_id"]: r for r in mine.pairs}
    assert len(a) > 5 and set(a) == set(b)
    for pid, r in a.items():
        assert b[pid]["split"] == r["split"] == "train"
        assert abs(b[pid]["overlap"] - r["overlap"]) < 1e-3
        assert np.allclose(b[pid]["cloud_to_image"], r["cloud_to_image"], atol=1e-9)
        assert b[pid]["image_file"].startswith("data/myflat/scan_a/")
    assert mine.summary["fragments"]["written"] == ref.summary["fragments"]["written"] == 4


def test_split_rules_of_the_generic_card(tmp_path, format_fixture):
    from helpers import fixture_sequence

    for scene, seq in (("flat", "monday"), ("flat", "tuesday"), ("office", "run-1"), ("office", "run-2"),
                       ("bad name", "x")):
        fixture_sequence(format_fixture, tmp_path / scene / seq, range(2))
    names = lambda seqs: {(s.scene, s.sequence): s.split_of_frame[s.frames[0].index] for s in seqs}  # noqa: E731
    seqs, notes = discover(tmp_path, _card("rgbd", rule="lists", train=["flat"], test=["office/run-2"]))
    assert names(seqs) == {("flat", "monday"): "train", ("flat", "tuesday"): "train", ("office", "run-2"): "test"}
    assert {n["sequence"]: n["reason"][:20] for n in notes} == {"x": "name is not a plain ", "run-1": "sequence in no split"}
    seqs, _ = discover(tmp_path, _card("rgbd", rule="share", test_share=0.25, val_share=0.25, seed=1))
    assert sorted(names(seqs).values()) == ["test", "train", "train", "val"]
    assert names(seqs) == names(discover(tmp_path, _card("rgbd", rule="share", test_share=0.25, val_share=0.25,
                                                         seed=1))[0])       # seeded: the same every time
    with pytest.raises(ValueError, match="no scene or scene/sequence"):
        discover(tmp_path, _card("rgbd", rule="lists", train=["kitchen"]))
    with pytest.raises(ValueError, match="both train and test"):
        discover(tmp_path, _card("rgbd", rule="lists", train=["flat"], test=["flat/monday"]))
