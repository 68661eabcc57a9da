import os
import subprocess
import sys
from pathlib import Path

import pytest

from i2pbench.protocol import available_protocols, load_protocol

REPO = Path(__file__).resolve().parents[1]


def test_shipped_cards_load():
    names = available_protocols()
    assert {"7scenes", "7scenes-mini", "rgbdv2", "synthetic"} <= set(names)
    for name in names:
        card = load_protocol(name)
        assert card.name == name and card.version
        assert card.pairs["fragment_frames"] == 25 and card.pairs["voxel_size_m"] == 0.025
        assert card.pairs["overlap_radius_m"] == 0.0375
    assert load_protocol("7scenes").pairs["overlap_threshold"] == 0.5
    assert load_protocol("rgbdv2").pairs["overlap_threshold"] == 0.3


def test_official_split_table_matches_protocol_md():
    split = load_protocol("7scenes").split
    assert split["test"]["redkitchen"] == [3, 4, 6, 12, 14]
    assert split["train"]["office"] == [1, 3, 4, 5, 8, 10]
    assert sum(len(v) for v in split["train"].values()) == 28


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
