"""Training on several prepared folders at once: the slot rule of MixedTrainPairs (every pair each
epoch, shares by weight), the --mix option refusing bad input, and a mixed run recording its sources."""

import json

import pytest
from typer.testing import CliRunner

from i2pbench.cli import app
from i2pbench.loader import MixedTrainPairs, parse_mix


class _Source:
    def __init__(self, name, n):
        self.folder, self.n = name, n

    def __len__(self):
        return self.n

    def load(self, i, color=True):
        assert 0 <= i < self.n
        return self.folder, i


def test_every_pair_is_drawn_each_epoch_with_shares_by_weight():
    small, large = _Source("small", 7), _Source("large", 40)
    mix = MixedTrainPairs([small, large], [1.0, 1.0])
    drawn = [mix.load(s) for s in range(len(mix))]
    by_source = {name: [i for n, i in drawn if n == name] for name in ("small", "large")}
    assert set(by_source["small"]) == set(range(7)) and set(by_source["large"]) == set(range(40))
    assert len(by_source["small"]) == len(by_source["large"]) == 40       # equal weights: equal shares
    counts = [by_source["small"].count(i) for i in range(7)]
    assert max(counts) - min(counts) <= 1                                  # repeats spread evenly
    heavy = MixedTrainPairs([small, large], [3.0, 1.0])
    n_small = sum(1 for s in range(len(heavy)) if heavy.locate(s)[0] == 0)
    assert n_small / len(heavy) == pytest.approx(0.75, abs=0.01)
    one = MixedTrainPairs([large], [5.0])
    assert [one.load(s)[1] for s in range(len(one))] == list(range(40))    # one source: itself, in order
    with pytest.raises(IndexError):
        mix.locate(len(mix))
    with pytest.raises(ValueError, match="empty.*no train pairs|no train pairs"):
        MixedTrainPairs([small, _Source("empty", 0)], [1, 1])


def test_mix_specs_are_checked():
    assert parse_mix("data/a") == (parse_mix("data/a:1")[0], 1.0)
    assert parse_mix("data/a:2.5")[1] == 2.5
    for bad, message in (("data/a:x", "must be a number"), ("data/a:0", "> 0"), ("data/a:-1", "> 0")):
        with pytest.raises(ValueError, match=message):
            parse_mix(bad)


def test_a_mixed_run_trains_and_records_its_sources(tiny_synthetic, many_pairs, tmp_path):
    runner = CliRunner()
    out = tmp_path / "run"
    args = ["train", "teacher", "--data", str(tiny_synthetic[2].out), "--mix", f"{many_pairs.out}:3",
            "--out", str(out), "--max-steps", "1", "--param", "max_points_train=1500", "--workers", "0",
            "--val-pairs", "0", "--threads", "1"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "run.json").read_text())["config"]
    assert cfg["mix"] == [{"data": str(many_pairs.out.resolve()), "weight": 3.0, "protocol": "synthetic",
                           "train_pairs": cfg["mix"][0]["train_pairs"]}] and cfg["mix"][0]["train_pairs"] > 0
    bad = runner.invoke(app, args[:4] + ["--mix", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r2")])
    assert bad.exit_code == 2 and "nowhere" in bad.output and not (tmp_path / "r2").exists()
