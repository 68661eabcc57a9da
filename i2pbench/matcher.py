"""The matcher contract (DESIGN.md) and the entry-point registry.

A matcher is a class registered under the ``i2pbench.matchers`` entry-point group::

    class MyMatcher(Matcher):
        name = "mine"
        description = "one line shown by `i2pbench matchers`"
        Params = MyParams                         # optional: a dataclass of typed parameters (--param)
        def __init__(self, **params): ...        # stores parameters, does nothing else
        def setup(self, device="cpu"): ...        # loads weights, builds modules; returns self
        def match(self, pair: Pair) -> Correspondences: ...

Matchers that need the ground truth (oracles) set ``uses_ground_truth = True``; only they are
given the :class:`~i2pbench.types.Target`, and results mark them as oracles. Matchers that read the
query depth (2D3D-MATR masks image patches without depth, as its reference does) set
``uses_query_depth = True``; they get ``Pair.depth`` and run.json records it.
"""

from __future__ import annotations

import difflib
from importlib.metadata import entry_points
from typing import ClassVar

from .params import validate
from .types import Correspondences, Pair, Target

GROUP = "i2pbench.matchers"


class Matcher:
    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    uses_ground_truth: ClassVar[bool] = False
    uses_query_depth: ClassVar[bool] = False

    # a dataclass declaring the parameters (types, defaults, help); None = accepts anything
    # (third-party plug-ins written before declared parameters)
    Params: ClassVar[type | None] = None

    def __init__(self, **params):
        if self.Params is not None:   # unknown names and wrong types fail here, before any work
            params = validate(self.Params, params, f"matcher {self.name!r}")
        self.params = dict(params)

    @property
    def opts(self):
        """The parameters as the declared dataclass (defaults filled in)."""
        return self.Params(**self.params) if self.Params is not None else None

    def setup(self, device: str = "cpu") -> "Matcher":
        self.device = device
        return self

    @classmethod
    def example_params(cls, workdir) -> dict:
        """Parameters with which the conformance tests can run this matcher (e.g. a checkpoint
        made in ``workdir``); matchers that need none return {}."""
        return {}

    def match(self, pair: Pair, target: Target | None = None) -> Correspondences:  # pragma: no cover
        raise NotImplementedError


class UnknownMatcherError(LookupError):
    pass


def registered() -> dict:
    """name -> entry point, without importing any matcher module (lazy)."""
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def matcher_class(name: str) -> type[Matcher]:
    eps = registered()
    if name not in eps:
        close = difflib.get_close_matches(name, list(eps), n=3, cutoff=0.4)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise UnknownMatcherError(f"unknown matcher {name!r}{hint} (registered: {', '.join(sorted(eps))})")
    return eps[name].load()


def create_matcher(name: str, **params) -> Matcher:
    return matcher_class(name)(**params)
