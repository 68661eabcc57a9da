"""What the commands choose when an option is left out, so that the short forms run as written:

- the data: the one prepared folder under ``data/`` (a folder with ``pairs.jsonl``); with none the
  command says how to make one, with several it refuses and lists them (``--data`` picks);
- the output: ``runs/<matcher>-<data folder name>`` for ``eval`` and ``train``;
- the checkpoint: the zoo's default for the matcher and the data's card (:mod:`i2pbench.zoo`);
- ``train teamatch``: starts from the zoo's teacher for the card, as the TeaMatch recipe does.

Every choice is returned with a sentence saying what was chosen, which the CLI prints.
"""

from __future__ import annotations

import json
from pathlib import Path

from .zoo import ZooEntry, default_entry, load_zoo

DATA_ROOT = Path("data")
RUNS_ROOT = Path("runs")


class DefaultError(ValueError):
    pass


def prepared_folders(root: Path = DATA_ROOT) -> list[Path]:
    """Prepared folders directly under ``root`` (those holding a pairs.jsonl), sorted."""
    return sorted(p.parent for p in root.glob("*/pairs.jsonl")) if root.is_dir() else []


def choose_data(data: Path | None, root: Path = DATA_ROOT) -> tuple[Path, str | None]:
    """(prepared folder, what was chosen or None when ``data`` was given)."""
    if data is not None:
        return data, None
    found = prepared_folders(root)
    if not found:
        raise DefaultError(f"no prepared folder under {root}/ and no --data: run `i2pbench prepare synthetic` "
                           "(the built-in benchmark) or `i2pbench prepare 7scenes --raw DIR` first")
    if len(found) > 1:
        raise DefaultError(f"several prepared folders under {root}/ ({', '.join(str(p) for p in found)}); "
                           "pick one with --data")
    return found[0], f"data: {found[0]} (the one prepared folder under {root}/)"


def card_of(data: Path) -> str:
    """The protocol card name a prepared folder was made with (its summary.json)."""
    try:
        return json.loads((Path(data) / "summary.json").read_text())["protocol"]["name"]
    except (OSError, ValueError, KeyError) as exc:
        raise DefaultError(f"{data}: not a prepared folder (summary.json: {exc})") from None


def choose_out(out: Path | None, matcher: str, data: Path) -> tuple[Path, str | None]:
    if out is not None:
        return out, None
    chosen = RUNS_ROOT / f"{matcher}-{Path(data).name}"
    return chosen, f"output: {chosen}"


def choose_checkpoint(checkpoint: str | None, matcher: str, data: Path) -> tuple[Path | None, str | None]:
    """(weights file or None for a matcher without zoo models, what was chosen)."""
    from .zoo import resolve_checkpoint

    if checkpoint is not None:
        path = resolve_checkpoint(checkpoint)
        return path, (f"checkpoint: zoo model {checkpoint} ({path})" if str(path) != str(checkpoint) else None)
    zoo = load_zoo()
    if not any(e.matcher == matcher for e in zoo.values()):
        return None, None          # a matcher without weights (oracle, random): nothing to choose, nothing read
    card = card_of(data)
    entry = default_entry(matcher, card, zoo)
    return entry.verified_path(), f"checkpoint: {entry.name} ({entry.path}), the zoo's {matcher} for {card}"


def init_for_training(trainer: str, init: str | None, data: Path, scratch: bool) -> tuple[Path | None, str | None]:
    """The start of a training run: ``--init`` (a file or a zoo name), or, for ``teamatch``
    without one, the zoo's teacher for the card (the TeaMatch recipe fine-tunes a teacher);
    ``scratch`` (--scratch) keeps random weights."""
    from .zoo import resolve_checkpoint

    if init is not None:
        path = resolve_checkpoint(init)
        return path, (f"init: zoo model {init} ({path})" if str(path) != str(init) else None)
    if trainer != "teamatch" or scratch:
        return None, None
    card = card_of(data)
    entry: ZooEntry | None = default_entry("teacher", card, load_zoo())
    if entry is None:
        return None, "init: none (the zoo has no teacher); training from scratch"
    return entry.verified_path(), (f"init: {entry.name} ({entry.path}), the zoo's teacher for {card} "
                                   "(--scratch to start from random weights)")


def evaluated_runs(root: Path = RUNS_ROOT) -> list[Path]:
    """Every ``eval --out`` folder under ``root`` (folders whose occlusion-* runs hold an evaluation), sorted."""
    outs = {s.parent.parent.parent for s in root.glob("**/occlusion-*/eval-*/summary.json")}
    return sorted(outs)
