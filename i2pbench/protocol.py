"""Protocol cards: TOML files that fix a benchmark's data, pair construction and evaluation.

Cards live in ``protocols/`` in the repository and are installed as the ``i2pbench.protocols``
package, so ``load_protocol("7scenes")`` works from any folder. A path to a ``.toml`` file is
accepted too. Each card has a ``version``; :func:`section_hash` gives stable hashes of parts of a
card so that changing, say, pair construction invalidates prepared data but not evaluation.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Protocol:
    """A parsed protocol card.

    Attributes:
        name: card name (file stem).
        version: card version string.
        data: the whole TOML document as nested dicts.
        source_text: the card's text as read (copied into every prepared folder).
    """

    name: str
    version: str
    data: dict[str, Any]
    source_text: str

    def section(self, key: str) -> dict[str, Any]:
        return dict(self.data.get(key, {}))

    @property
    def dataset(self) -> dict[str, Any]:
        return self.section("dataset")

    @property
    def split(self) -> dict[str, Any]:
        return self.section("split")

    @property
    def pairs(self) -> dict[str, Any]:
        return self.section("pairs")

    def section_hash(self, *keys: str) -> str:
        """sha256 (first 16 hex digits) of the canonical JSON of the named sections."""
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
        ValueError: the card lacks ``name``/``version``.
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.exists():
        text = path.read_text()
    else:
        res = resources.files("i2pbench.protocols").joinpath(f"{name_or_path}.toml")
        if not res.is_file():
            raise FileNotFoundError(
                f"unknown protocol {str(name_or_path)!r}; shipped cards: {', '.join(available_protocols())}"
            )
        text = res.read_text()
    data = tomllib.loads(text)
    for key in ("name", "version"):
        if key not in data:
            raise ValueError(f"protocol card {name_or_path}: missing top-level '{key}'")
    return Protocol(name=data["name"], version=str(data["version"]), data=data, source_text=text)
