import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from i2pbench.protocol import available_protocols, load_protocol
from i2pbench.protocol_spec import CardError

REPO = Path(__file__).resolve().parents[1]


def test_shipped_cards_load():
    names = available_protocols()
    assert {"7scenes", "7scenes-mini", "rgbdv2", "synthetic"} <= set(names)
    for name in names:
        card = load_protocol(name)
        assert card.name == name and card.version
        # 25-frame windows everywhere but the measurement card, whose 5-frame windows reach the
        # published test-pair count with few rendered frames (its header says so)
        assert card.pairs.fragment_frames == (5 if name == "synthetic-scale" else 25), name
        assert card.pairs.voxel_size_m == 0.025
        assert card.pairs.overlap_radius_m == 0.0375
    assert load_protocol("7scenes").pairs.overlap_threshold == 0.5
    assert load_protocol("rgbdv2").pairs.overlap_threshold == 0.3


def test_official_split_table_matches_protocol_md():
    split = load_protocol("7scenes").split
    assert split.test["redkitchen"] == [3, 4, 6, 12, 14]
    assert split.train["office"] == [1, 3, 4, 5, 8, 10]
    assert sum(len(v) for v in split.train.values()) == 28


def test_unknown_card_lists_the_known_ones():
    with pytest.raises(FileNotFoundError, match="7scenes-mini"):
        load_protocol("7scene")


def test_cards_are_found_when_installed_outside_the_repo(tmp_path):
    """A non-editable install (pip install --no-deps --target) finds its cards from another folder."""
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(REPO)], check=True, capture_output=True)
    assert (target / "i2pbench" / "protocols" / "7scenes.toml").is_file()
    assert (target / "i2pbench_matchers" / "__init__.py").is_file()
    code = "import i2pbench.protocol as p; print(p.__file__); print(','.join(p.available_protocols()))"
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, check=True,
                         capture_output=True, text=True).stdout.splitlines()
    assert out[0].startswith(str(target))
    assert "7scenes-mini" in out[1].split(",")


def _card(tmp_path, edit, base="7scenes-mini"):
    """A shipped card's text with ``edit(text)`` applied, written to a file and loaded."""
    text = edit(load_protocol(base).source_text)
    path = tmp_path / "card.toml"
    path.write_text(text)
    return load_protocol(path)


def test_every_key_of_every_shipped_card_is_read_by_a_typed_section():
    """Defaults live in the specs: a shipped card restates them, and the parser agrees on every value."""
    import tomllib

    for name in available_protocols():
        card = load_protocol(name)
        data = tomllib.loads(card.source_text)
        for key, value in data["pairs"].items():
            assert getattr(card.pairs, key) == (tuple(value) if isinstance(value, list) else value), (name, key)
        for key, value in data["evaluation"].items():
            assert getattr(card.evaluation, key) == value, (name, key)
        assert card.dataset.intrinsics.intrinsics.width == 640


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("overlap_threshold = 0.5", "overlap_treshold = 0.5"), r"\[pairs\] has no key 'overlap_treshold'; did you mean 'overlap_threshold'"),
    (lambda t: t + "\n[evalutaion]\naggregate = 'x'\n", r"has no key 'evalutaion'; did you mean 'evaluation'"),
    (lambda t: t.replace("fragment_frames = 25", 'fragment_frames = "25 frames"'), r"\[pairs\] fragment_frames='25 frames': expected int"),
    (lambda t: t.replace('fusion = "backproject"', 'fusion = "tsdff"'), r"fusion = 'tsdff': expected one of 'backproject', 'tsdf'"),
    (lambda t: t.replace('rule = "official"', 'rule = "share"'), r"rule = 'share': expected one of 'official'"),
    (lambda t: t.replace('aggregate = "mean-over-scenes"', 'aggregate = "median"'), r"aggregate = 'median'"),
    (lambda t: t.replace("image_size = [480, 640]", "image_size = [240, 320]"), r"image_size = \[240, 320\] disagrees"),
    (lambda t: t.replace("max_depth_m = 6.0", "max_depth_m = -1.0"), r"max_depth_m = -1.0: expected a number > 0"),
    (lambda t: t.replace('image_frame = "first"', 'image_frame = "middle"'), r"image_frame = 'middle'"),
    (lambda t: t.replace("sequence = 1\n", ""), r"frame_ranges\[0\].*sequence"),
])
def test_a_bad_card_is_refused_naming_the_file_section_and_key(tmp_path, edit, message):
    with pytest.raises(CardError, match=message) as info:
        _card(tmp_path, edit)
    assert str(tmp_path / "card.toml") in str(info.value)


def test_keys_a_split_rule_does_not_read_are_refused(tmp_path):
    with pytest.raises(CardError, match="test_share is not read under rule = 'official'"):
        _card(tmp_path, lambda t: t.replace('val_rule = "last-train-sequence"', 'val_rule = "none"\ntest_share = 0.3'))
    # rgbd's placeholder lists are empty under rule = "share"; filled, they would do nothing: refused
    with pytest.raises(CardError, match="train is not read under rule = 'share'"):
        _card(tmp_path, lambda t: t.replace("seed = 0\n", 'seed = 0\ntrain = ["kitchen"]\n'), base="rgbd")
    with pytest.raises(CardError, match="seed is not read under rule = 'lists'"):
        _card(tmp_path, lambda t: t.replace('rule = "share"', 'rule = "lists"'), base="rgbd")
    # the card's own instructions for the other rule give a valid card
    lists = _card(tmp_path, lambda t: t.replace('rule = "share"\ntest_share = 0.25\nval_share = 0.0\nseed = 0\n', "")
                  .replace("# rule = \"lists\"\n# train", "rule = \"lists\"\ntrain").replace("# val = []\n# test", "val = []\ntest"),
                  base="rgbd")
    assert lists.split.rule == "lists" and list(lists.split.test) == ["office/run-2"]


def test_card_sections_are_typed_and_frozen():
    card = load_protocol("7scenes-mini")
    assert card.split.frame_range("redkitchen", 1).split_of(400) == "test"
    assert card.split.frame_range("redkitchen", 1).split_of(399) == "train"
    assert card.split.frame_range("redkitchen", 2) is None
    assert card.input.patch_grid == (24, 32) and card.evaluation.summary_key == "mean_over_scenes"
    with pytest.raises(AttributeError):
        card.pairs.overlap_threshold = 0.3


def test_generalisation_cards_keep_their_test_views_away_from_training():
    far = load_protocol("7scenes-far").split.frame_ranges[0]
    assert far.scene == "redkitchen" and far.test[0] - far.train[1] >= 151 and far.val is None
    far_q5, far_card = load_protocol("7scenes-far-q5"), load_protocol("7scenes-far")
    # more train queries, the same views, pair rule and scoring
    assert far_q5.split == far_card.split and far_q5.evaluation == far_card.evaluation
    assert far_q5.pairs == replace(far_card.pairs, train_query_stride=5)
    train = load_protocol("synthetic-train")
    unseen = load_protocol("synthetic-unseen")
    test_only = [f"room{i:02d}" for i in range(train.synthetic.scenes - train.synthetic.test_scenes,
                                                train.synthetic.scenes)]
    assert list(unseen.dataset.scenes) == test_only == ["room14", "room15"]
    assert unseen.synthetic == train.synthetic and unseen.pairs == train.pairs     # the same frames, the same rule
