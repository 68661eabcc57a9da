"""Protocol cards: TOML files that fix a benchmark's data, pair construction and evaluation.

Cards live in ``protocols/`` in the repository and are installed as the ``i2pbench.protocols``
package, so ``load_protocol("7scenes")`` works from any folder. A path to a ``.toml`` file is
accepted too. Each card is parsed once into typed sections (:mod:`i2pbench.protocol_spec`: unknown
keys and wrong types are refused at load time); :func:`Protocol.section_hash` gives stable hashes
of parts of a card so that changing, say, pair construction invalidates prepared data but not
evaluation.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import tomllib

from .protocol_spec import (
    CardError,
    DatasetSpec,
    EvaluationSpec,
    InputSpec,
    PairRule,
    SplitSpec,
    SyntheticSpec,
    parse_card,
)


@dataclass(frozen=True)
class Protocol:
    """A parsed protocol card.

    Attributes:
        name: card name (file stem).
        version: card version string.
        data: the whole TOML document as nested dicts (hashed as written: see :meth:`section_hash`).
        source_text: the card's text as read (copied into every prepared folder).
        dataset, split, synthetic, pairs, input, evaluation: the typed sections (``synthetic`` is
            None unless the card renders the built-in benchmark).

    Raises:
        CardError: on construction, for an unknown key, a wrong type or an out-of-range value.
    """

    name: str
    version: str
    data: dict[str, Any]
    source_text: str
    dataset: DatasetSpec = field(init=False, repr=False)
    split: SplitSpec = field(init=False, repr=False)
    synthetic: SyntheticSpec | None = field(init=False, repr=False)
    pairs: PairRule = field(init=False, repr=False)
    input: InputSpec = field(init=False, repr=False)
    evaluation: EvaluationSpec = field(init=False, repr=False)

    def __post_init__(self):
        for key, spec in parse_card(self.data, self.name).items():
            object.__setattr__(self, key, spec)

    @property
    def description(self) -> str:
        return str(self.data.get("description", ""))

    def section_hash(self, *keys: str) -> str:
        """sha256 (first 16 hex digits) of the canonical JSON of the named sections as written.

        Hashes the card's values, not the typed defaults, so that prepared folders and runs keep
        their hashes across releases that only add keys with defaults."""
        payload = json.dumps({k: self.data.get(k) for k in keys}, sort_keys=True, default=str)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


def available_protocols() -> list[str]:
    """Names of the cards shipped with the package."""
    root = resources.files("i2pbench.protocols")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_protocol(name_or_path: str | Path) -> Protocol:
    """Load a shipped card by name (``7scenes``) or any card by path.

    Raises:
        FileNotFoundError: unknown name (the message lists the shipped cards).
        CardError: the card is not valid TOML, lacks ``name``/``version``, or has an unknown key,
            a wrong type or an out-of-range value (the message names the card, section and key).
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.exists():
        text, source = path.read_text(), str(path)
    else:
        res = resources.files("i2pbench.protocols").joinpath(f"{name_or_path}.toml")
        if not res.is_file():
            raise FileNotFoundError(
                f"unknown protocol {str(name_or_path)!r}; shipped cards: {', '.join(available_protocols())}"
            )
        text, source = res.read_text(), str(name_or_path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CardError(f"protocol card {source}: not valid TOML ({exc})") from None
    for key in ("name", "version"):
        if key not in data:
            raise CardError(f"protocol card {source}: missing top-level '{key}'")
    try:
        return Protocol(name=data["name"], version=str(data["version"]), data=data, source_text=text)
    except CardError as exc:
        # name the file as well as the card name when it was loaded from a path
        raise CardError(str(exc).replace(f"protocol card {data['name']}", f"protocol card {source}", 1)) from None
