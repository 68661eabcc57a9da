"""The model zoo: shipped checkpoints by name (``checkpoints/zoo.toml``).

Each ``[[model]]`` entry of the manifest describes one file in the manifest's folder::

    name, file, sha256         # the file and its content hash, checked before a load
    matcher, preset            # the plug-in that loads it and the model preset it was built with
    trained_on                 # the data card of its (last) training stage
    steps, cpu_hours           # optimiser steps of the whole chain; summed step wall time in hours
    experiment                 # the experiments/*.toml file that makes it again
    default_for                # data cards on which it is the matcher's default checkpoint
    metrics.<card>             # headline IR / FMR / RR / PIR (%, mean over scenes, occlusion 0,
                               # one PnP order) measured on that card; results/<card>/<name>/ holds
                               # the evaluation they come from

``--checkpoint`` accepts a file path or a zoo name; a matcher that has zoo entries and is run
without ``--checkpoint`` gets the entry whose ``default_for`` names the card being evaluated.
The manifest is located by ``I2PBENCH_ZOO`` (a path to a zoo.toml), else the repository's
``checkpoints/zoo.toml`` beside the installed package, else ``./checkpoints/zoo.toml``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import tomllib

from .files import file_sha256

_FIELDS = ("name", "file", "sha256", "matcher", "preset", "trained_on", "steps", "cpu_hours", "experiment")


class ZooError(ValueError):
    """A zoo name that is not listed, a file that is missing or altered, a malformed manifest."""


@dataclass(frozen=True)
class ZooEntry:
    name: str
    file: str
    sha256: str
    matcher: str
    preset: str
    trained_on: str
    steps: int
    cpu_hours: float
    experiment: str
    default_for: tuple[str, ...] = ()
    metrics: dict = field(default_factory=dict)
    note: str = ""
    root: Path = Path(".")

    @property
    def path(self) -> Path:
        return self.root / self.file

    def verified_path(self) -> Path:
        """The file, after checking that it exists and has the recorded sha256."""
        if not self.path.is_file():
            raise ZooError(f"zoo model {self.name!r}: {self.path} is missing")
        got = file_sha256(self.path)
        if got != self.sha256:
            raise ZooError(f"zoo model {self.name!r}: {self.path} has sha256 {got[:12]}..., the manifest "
                           f"records {self.sha256[:12]}... (altered or replaced file)")
        return self.path


def zoo_path() -> Path:
    """Where the manifest is read from (see the module docstring)."""
    env = os.environ.get("I2PBENCH_ZOO")
    if env:
        return Path(env)
    beside = Path(__file__).resolve().parents[1] / "checkpoints" / "zoo.toml"
    return beside if beside.is_file() else Path("checkpoints") / "zoo.toml"


def load_zoo(path: str | Path | None = None) -> dict[str, ZooEntry]:
    """name -> entry, in manifest order ({} when there is no manifest)."""
    path = Path(path) if path is not None else zoo_path()
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ZooError(f"{path}: {exc}") from None
    out: dict[str, ZooEntry] = {}
    for i, row in enumerate(data.get("model", []), 1):
        missing = [k for k in _FIELDS if k not in row]
        unknown = sorted(set(row) - set(_FIELDS) - {"default_for", "metrics", "note"})
        if missing or unknown:
            raise ZooError(f"{path}: model #{i}: " + (f"missing {', '.join(missing)}" if missing else "")
                           + ("; " if missing and unknown else "") + (f"unknown {', '.join(unknown)}" if unknown else ""))
        if Path(row["file"]).name != row["file"]:   # files live in the manifest's folder, nowhere else
            raise ZooError(f"{path}: model {row['name']!r}: file {row['file']!r} must be a bare file name")
        if row["name"] in out:
            raise ZooError(f"{path}: model name {row['name']!r} is listed twice")
        out[row["name"]] = ZooEntry(**{k: row[k] for k in _FIELDS}, default_for=tuple(row.get("default_for", ())),
                                    metrics=dict(row.get("metrics", {})), note=row.get("note", ""),
                                    root=path.parent)
    return out


def resolve_checkpoint(text: str | Path, zoo: dict[str, ZooEntry] | None = None) -> Path:
    """A ``--checkpoint`` value: an existing file as it is, else a zoo name (verified)."""
    p = Path(text)
    if p.is_file():
        return p
    zoo = load_zoo() if zoo is None else zoo
    if str(text) in zoo:
        return zoo[str(text)].verified_path()
    if p.is_dir():
        raise ZooError(f"--checkpoint {text}: is a directory, expected a file or a zoo name")
    names = ", ".join(zoo) or "none (no checkpoints/zoo.toml)"
    raise ZooError(f"--checkpoint {text}: no such file and no zoo model of that name (`i2pbench models` lists "
                   f"them: {names})")


def default_entry(matcher: str, card: str, zoo: dict[str, ZooEntry] | None = None) -> ZooEntry | None:
    """The zoo's default checkpoint of ``matcher`` for data card ``card``; None when the zoo has no
    model for this matcher at all (a matcher without weights, such as the oracle). A matcher with
    zoo models but none for this card is refused, listing them."""
    zoo = load_zoo() if zoo is None else zoo
    mine = [e for e in zoo.values() if e.matcher == matcher]
    if not mine:
        return None
    for e in mine:
        if card in e.default_for:
            return e
    raise ZooError(f"the zoo has no default {matcher} checkpoint for card {card!r}; give --checkpoint with a file "
                   f"or one of: {', '.join(e.name for e in mine)}")
