"""Every registered matcher goes through the same checks (scikit-learn's parametrize_with_checks idea)."""

import dataclasses

import numpy as np
import pytest
from scenes import box_scene, known_transform

from i2pbench.matcher import UnknownMatcherError, create_matcher, matcher_class, registered
from i2pbench.types import Correspondences, Pair, Target

NAMES = sorted(registered())


def run(m, pair, target):
    return m.match(pair, target) if m.uses_ground_truth else m.match(pair)


def test_baselines_are_registered():
    assert {"oracle", "random"} <= set(NAMES)
    with pytest.raises(UnknownMatcherError, match="did you mean oracle"):
        matcher_class("oracel")


def _pair_for(cls, pair, target):
    """As the harness: matchers that declare uses_query_depth get the query depth."""
    return dataclasses.replace(pair, depth=target.depth) if cls.uses_query_depth else pair


@pytest.mark.parametrize("name", NAMES)
def test_conformance(name, tmp_path):
    cls = matcher_class(name)
    assert cls.name == name
    check_matcher(cls, cls.example_params(tmp_path), tmp_path)


def check_matcher(cls, params: dict, tmp_path) -> None:
    """The contract every matcher keeps (also run on the README's example matcher)."""
    assert cls.name and cls.description
    pair, target, _ = box_scene(known_transform())
    pair = _pair_for(cls, pair, target)
    m = cls(**params).setup("cpu")
    c = run(m, pair, target).check()
    assert isinstance(c, Correspondences) and len(c) > 0
    assert c.pixels.dtype == np.float32 and c.pixels.shape[1] == 2
    assert c.points.dtype == np.float32 and c.points.shape[1] == 3 and c.scores.shape == (len(c),)
    assert np.all(np.isfinite(c.pixels)) and np.all(np.isfinite(c.points)) and np.all(np.isfinite(c.scores))
    h, w = pair.image.shape[:2]
    assert np.all(c.pixels >= -0.5) and np.all(c.pixels[:, 0] <= w - 0.5) and np.all(c.pixels[:, 1] <= h - 0.5)
    # every returned point is a point of the given cloud
    cloud = {tuple(p) for p in pair.points.tolist()}
    assert all(tuple(p) in cloud for p in c.points[:200].tolist())
    # deterministic under a seed
    c2 = run(cls(**params).setup("cpu"), pair, target)
    assert np.array_equal(c.pixels, c2.pixels) and np.array_equal(c.points, c2.points)
    # an empty cloud gives an empty result, not a crash
    empty = Pair(pair.pair_id, pair.scene, pair.image, pair.intrinsics, np.zeros((0, 3), np.float32), pair.depth,
                 pair.seed)
    assert len(run(m, empty, target).check()) == 0


@pytest.mark.parametrize("name", NAMES)
def test_no_ground_truth_reaches_ordinary_matchers(name, monkeypatch, tmp_path):
    """The harness hands the Target only to matchers that declare uses_ground_truth (oracles)."""
    from i2pbench import predict as predict_mod

    seen = {}
    cls = matcher_class(name)
    m = create_matcher(name, **cls.example_params(tmp_path)).setup("cpu")
    orig = m.match

    def spy(*args, **kwargs):
        seen["args"] = list(args) + list(kwargs.values())
        return orig(*args, **kwargs)

    m.match = spy
    pair, target, _ = box_scene()
    predict_mod._timed_match(m, _pair_for(cls, pair, target), target, "cpu")
    got = seen["args"]
    assert len(got) == (2 if cls.uses_ground_truth else 1) and isinstance(got[0], Pair)
    # what the matcher received: no Target unless it is an oracle, and the depth only when declared
    assert any(isinstance(a, Target) for a in got) == cls.uses_ground_truth
    assert (got[0].depth is not None) == cls.uses_query_depth
