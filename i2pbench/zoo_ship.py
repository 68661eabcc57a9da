"""Shipping a training run into the model zoo (``i2pbench zoo ship`` / ``i2pbench zoo metrics``).

``ship_run`` turns a finished run folder (``runs/<experiment>/<arm>-s<seed>/`` with ``model.pt``,
``run.json`` and ``train_log.csv``) into a zoo model in one step:

- ``checkpoints/<name>.pt``: a float16 copy of ``model.pt`` without the training settings
  (``ship_checkpoint``; loading casts it back to float32);
- its sha256, matcher (the run's trainer), preset and training card (``run.json``);
- ``steps`` and ``cpu_hours`` of the whole chain: the run's own steps and summed step wall time
  (``train_log.csv``'s ``time_s``), plus those of the model it was initialised from (``--init``),
  found as a zoo file of the same name or, for an ``arm:`` start, as that run's folder (followed
  back to the first run of the chain), checked against the start file's sha256 that the trainer
  records in ``run.json`` (``init_sha256``);
- ``experiment``: ``experiments/<experiment>.toml#<arm>-s<seed>`` when the run folder sits where
  ``i2pbench experiment run`` puts it, else what the caller gives;
- the run's ``run.json`` and ``train_log.csv`` copied to ``checkpoints/logs/<name>.*``;
- the ``[[model]]`` entry appended to (or, with ``replace``, rewritten in) ``zoo.toml``, whose
  comments and other entries are kept as they are.

A new file has no measured metrics: they come after its evaluation (``i2pbench results eval``),
with ``set_metrics``, which copies a committed occlusion-0 evaluation's headline numbers into the
entry after checking that it was made with this very file (its sha256).
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
from pathlib import Path

import tomllib
import torch

from .experiment import Experiment, ExperimentError, load_experiment, trained_steps
from .files import atomic_write_text, file_sha256, load_torch_file
from .zoo import ZooError, load_zoo

# what an inference checkpoint keeps when shipped (training settings and data paths stay behind)
_SHIPPED_KEYS = ("format", "preset", "config", "neighbor_limits", "loss", "trained_with", "trained_steps")
_NAME = re.compile(r"[a-z0-9][a-z0-9.-]*")
_METRICS = ("ir", "fmr", "rr", "pir")


def ship_checkpoint(src, dst, half: bool = True) -> dict:
    """Write a small copy of an inference checkpoint for shipping: float16 weights (loading casts
    them back to float32; results measured with the shipped file are those of the shipped file),
    no training settings. Returns the written dict."""
    ckpt = load_torch_file(src)
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("model"), dict):
        raise ValueError(f"{src}: no 'model' state dict in the checkpoint; nothing to ship")
    out = {k: ckpt[k] for k in _SHIPPED_KEYS if k in ckpt}
    out["model"] = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ckpt["model"].items()}
    out["shipped_from"] = {"file": str(src), "dtype": "float16" if half else "float32"}
    torch.save(out, dst)
    return out


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ZooError(f"{path}: missing (is this a training run folder?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ZooError(f"{path}: not a run.json ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict) or not isinstance(data.get("settings"), dict):
        raise ZooError(f"{path}: not a run.json (no config / settings)")
    return data


def step_seconds(run_dir: Path) -> list[tuple[int, float]]:
    """(step, seconds) of every row of one run's ``train_log.csv``, checked: a missing log, no
    step / time_s columns, an unreadable value or a non-finite / negative time is a ZooError."""
    path = run_dir / "train_log.csv"
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        raise ZooError(f"{path}: missing (is this a training run folder?)") from None
    if not rows or "time_s" not in rows[0] or "step" not in rows[0]:
        raise ZooError(f"{path}: no step / time_s rows")
    try:
        out = [(int(r["step"]), float(r["time_s"])) for r in rows]
    except (TypeError, ValueError) as exc:
        raise ZooError(f"{path}: unreadable step / time_s ({exc})") from None
    if not all(math.isfinite(t) and t >= 0 for _, t in out):
        raise ZooError(f"{path}: step times do not sum to a finite number of seconds")
    return out


def run_cost(run_dir: Path) -> tuple[int, float]:
    """(last logged step, summed step time in hours) of one run's ``train_log.csv``."""
    rows = step_seconds(run_dir)
    return rows[-1][0], sum(t for _, t in rows) / 3600.0


def chain_cost(init: str | None, zoo: dict, init_from: str | None = None, init_sha: str | None = None,
               _seen: tuple = ()) -> tuple[int, float, str]:
    """(steps, CPU hours, where from) of the model a run was initialised from; (0, 0, "") for a
    run from random weights. ``init_sha`` is the start file's sha256 as the run recorded it
    (``run.json``'s ``init_sha256``; runs from before it was recorded have only the path).
    ``init_from`` names the zoo model when the recorded path is neither a zoo file nor a run
    folder (e.g. a copy elsewhere)."""
    if init_from:
        if init_from not in zoo:
            raise ZooError(f"--init-from {init_from}: no zoo model of that name")
        e = zoo[init_from]
        return e.steps, e.cpu_hours, e.name
    if not init:
        return 0, 0.0, ""
    p = Path(init)
    by_file = {e.file: e for e in zoo.values()}
    if p.name in by_file:   # a zoo file, by name (the recorded path may be another machine's clone)
        e = by_file[p.name]
        if init_sha and init_sha != e.sha256:
            raise ZooError(f"the run started from {init} with sha256 {init_sha[:12]}..., not zoo model {e.name!r}'s "
                           f"file (replaced since); name the model it started from with --init-from")
        # without a recorded sha256, a file at the path now must still be the zoo's
        if not init_sha and p.is_file() and file_sha256(p) != e.sha256:
            raise ZooError(f"the run started from {init}, which is not zoo model {e.name!r}'s file (replaced "
                           "since, or another copy); name the model it started from with --init-from")
        return e.steps, e.cpu_hours, e.name
    run = p.parent
    if (run / "run.json").is_file() and (run / "train_log.csv").is_file():
        if run.resolve() in _seen:
            raise ZooError(f"{run}: the runs' --init chain loops")
        if init_sha and p.is_file() and file_sha256(p) != init_sha:
            raise ZooError(f"the run started from {init}, which has changed since (trained on?); its chain "
                           "cannot be read from that folder any more")
        info = _read_json(run / "run.json")
        steps, hours = run_cost(run)
        up_steps, up_hours, up = chain_cost(info["config"].get("init"), zoo, None, info.get("init_sha256"),
                                            _seen + (run.resolve(),))
        return steps + up_steps, hours + up_hours, f"{run}" + (f" <- {up}" if up else "")
    raise ZooError(f"the run started from {init}, which is neither a zoo file nor a run folder with "
                   "run.json and train_log.csv; name the zoo model it started from with --init-from")


def infer_experiment(run_dir: Path, experiments: Path) -> str | None:
    """``experiments/<file>.toml#<arm>-s<seed>`` for a folder ``runs/<name>/<arm>-s<seed>`` whose
    experiment file (the one with ``name = "<name>"``) has that arm; None otherwise."""
    m = re.fullmatch(r"(.+)-s(\d+)", run_dir.name)
    if not m or not experiments.is_dir():
        return None
    for path in sorted(experiments.glob("*.toml")):
        try:
            exp = load_experiment(path)
        except ExperimentError:
            continue
        if exp.name == run_dir.parent.name and any(a.name == m.group(1) and int(m.group(2)) in a.seeds
                                                   for a in exp.arms):
            return f"{path.relative_to(experiments.parent)}#{run_dir.name}"
    return None


def _toml_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)   # a JSON string is a valid TOML basic string


def _metrics_text(metrics: dict) -> str:
    cards = ", ".join(f"{_toml_str(card)} = {{ " + ", ".join(f"{k} = {m[k]:.1f}" for k in _METRICS if k in m) + " }"
                      for card, m in metrics.items())
    return "{ " + cards + " }"


def entry_text(e: dict) -> str:
    """One ``[[model]]`` block in the manifest's style (ends with a newline)."""
    lines = ["[[model]]"]
    for key in ("name", "file", "sha256", "matcher", "preset", "trained_on"):
        lines.append(f"{key} = {_toml_str(str(e[key]))}")
    lines += [f"steps = {int(e['steps'])}", f"cpu_hours = {float(e['cpu_hours']):.2f}",
              f"experiment = {_toml_str(e['experiment'])}"]
    if e.get("metrics"):
        lines.append(f"metrics = {_metrics_text(e['metrics'])}")
    if e.get("default_for"):
        lines.append("default_for = [" + ", ".join(_toml_str(c) for c in e["default_for"]) + "]")
    if e.get("note"):
        lines.append(f"note = {_toml_str(e['note'])}")
    return "\n".join(lines) + "\n"


def _split_blocks(text: str) -> tuple[str, list[str]]:
    """(header, blocks): the text before the first ``[[model]]`` line and each block from its
    ``[[model]]`` line to the next one."""
    parts = re.split(r"(?m)^(?=\[\[model\]\][ \t]*$)", text)
    return parts[0], parts[1:]


def _block_name(block: str) -> str | None:
    try:
        return tomllib.loads(block)["model"][0].get("name")
    except (tomllib.TOMLDecodeError, KeyError, IndexError):
        return None


def write_entry(manifest: Path, entry: dict, replace: bool) -> None:
    """Append ``entry`` to the manifest, or rewrite the block of the same name (``replace``); the
    new text is parsed and checked (``load_zoo``) before it replaces the file."""
    text = manifest.read_text(encoding="utf-8") if manifest.is_file() else ""
    header, blocks = _split_blocks(text)
    names = [_block_name(b) for b in blocks]
    new = entry_text(entry)
    if entry["name"] in names:
        if not replace:
            raise ZooError(f"{manifest}: model {entry['name']!r} is listed already (--replace rewrites it)")
        i = names.index(entry["name"])
        # keep what follows the block's own lines (blank lines, a comment heading the next block)
        tail = re.search(r"(\n(?:[ \t]*(?:#[^\n]*)?\n)*)\Z", blocks[i])
        blocks[i] = new + (tail.group(1)[1:] if tail and tail.group(1)[1:] else "\n" if i < len(blocks) - 1 else "")
    else:
        if blocks and not blocks[-1].endswith("\n\n"):
            blocks[-1] = blocks[-1].rstrip("\n") + "\n\n"
        elif not blocks and header and not header.endswith("\n\n"):
            header = header.rstrip("\n") + "\n\n"
        blocks.append(new)
    out = header + "".join(blocks)
    probe = manifest.with_name(f".{manifest.name}.check")
    try:
        probe.write_text(out, encoding="utf-8")
        load_zoo(probe)   # raises on a malformed result: the manifest is left as it was
    finally:
        probe.unlink(missing_ok=True)
    atomic_write_text(manifest, out)


def ship_run(run_dir: Path, name: str, manifest: Path, *, experiment: str | None = None, note: str | None = None,
             replace: bool = False, unfinished: bool = False, default_for: list[str] | None = None,
             init_from: str | None = None, experiments: Path = Path("experiments")) -> dict:
    """Ship ``run_dir``'s model as zoo model ``name`` (see the module docstring); returns the entry."""
    run_dir = Path(run_dir)
    if not _NAME.fullmatch(name):
        raise ZooError(f"--name {name!r}: use lower-case letters, digits, '.' and '-' (it becomes {name}.pt)")
    model_pt = run_dir / "model.pt"
    if not model_pt.is_file():
        raise ZooError(f"{model_pt}: missing (has the run exported its model?)")
    info = _read_json(run_dir / "run.json")
    cfg, settings = info["config"], info["settings"]
    matcher = info.get("task")
    if not isinstance(matcher, str) or not matcher:
        raise ZooError(f"{run_dir / 'run.json'}: no `task` (the trainer that made the run)")
    if not name.startswith(matcher + "-"):
        raise ZooError(f"--name {name!r}: a zoo model's name starts with its matcher's ({matcher}-...)")
    ckpt = load_torch_file(model_pt, what="exported model")   # weights-only, never code
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("trained_steps"), int):
        raise ZooError(f"{model_pt}: not an exported model (no trained_steps)")
    trained = ckpt["trained_steps"]
    last_logged, own_hours = run_cost(run_dir)
    if last_logged != trained:
        raise ZooError(f"{run_dir}: train_log.csv ends at step {last_logged} but model.pt holds step {trained} "
                       "(a run still writing, or files from different runs)")
    planned = int(settings.get("max_steps") or 0)
    if planned and trained < planned and not unfinished:
        raise ZooError(f"{run_dir}: trained {trained:,} of its {planned:,} steps; finish it (the same train command "
                       "with --resume) or pass --unfinished to ship it as it is")
    zoo = load_zoo(manifest)
    old = zoo.get(name)
    if old is not None and not replace:
        raise ZooError(f"{manifest}: model {name!r} is listed already (--replace rewrites it)")
    dst = manifest.parent / f"{name}.pt"
    if dst.exists() and old is None:
        raise ZooError(f"{dst} exists but is not in {manifest}; move it away first")
    for card in default_for or ():
        taken = [o.name for o in zoo.values() if o.matcher == matcher and card in o.default_for and o.name != name]
        if taken:
            raise ZooError(f"--default-for {card}: {taken[0]} is {matcher}'s default there already; "
                           f"take it off that entry's default_for first")
    chain_steps, chain_hours, chain = chain_cost(cfg.get("init"), zoo, init_from, info.get("init_sha256"))
    if experiment is None:
        experiment = infer_experiment(run_dir, experiments)
        if experiment is None:
            raise ZooError(f"{run_dir}: not an `i2pbench experiment run` folder (runs/<experiment>/<arm>-s<seed>) of "
                           f"a file in {experiments}/; give --experiment FILE#ARM")
    elif not Path(experiment.split("#")[0]).is_file():
        raise ZooError(f"--experiment {experiment}: no such file")
    trained_on = cfg.get("protocol") or Path(str(cfg.get("data", ""))).name
    if not trained_on:
        raise ZooError(f"{run_dir / 'run.json'}: no protocol or data folder recorded")
    entry = {"name": name, "file": dst.name, "matcher": matcher, "preset": str(cfg.get("preset", "cpu")),
             "trained_on": trained_on, "steps": trained + chain_steps, "cpu_hours": own_hours + chain_hours,
             "experiment": experiment, "metrics": {},
             "default_for": list(default_for) if default_for is not None else list(old.default_for if old else ()),
             "note": note if note is not None else (old.note if old else "")}
    logs = manifest.parent / "logs"
    # staged under their final names in a scratch folder, moved in once the manifest is written:
    # torch.save names the archive's inner folder after the file, so the bytes (and the sha256) do
    # not depend on where the copy was staged, and a refused entry leaves no file behind
    stage = manifest.parent / f".shipping-{name}"
    stage.mkdir(exist_ok=True)
    try:
        ship_checkpoint(model_pt, stage / dst.name)
        entry["sha256"] = file_sha256(stage / dst.name)
        for f in ("run.json", "train_log.csv"):
            shutil.copyfile(run_dir / f, stage / f"{name}.{f}")
        write_entry(manifest, entry, replace=old is not None)   # checked before it replaces the manifest
        logs.mkdir(exist_ok=True)
        (stage / dst.name).replace(dst)
        for f in ("run.json", "train_log.csv"):
            (stage / f"{name}.{f}").replace(logs / f"{name}.{f}")
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    entry["chain"] = chain
    entry["dropped_metrics"] = list(old.metrics) if old else []
    return entry


def set_metrics(name: str, cards: list[str], manifest: Path, results: Path = Path("results")) -> dict:
    """Copy the headline IR / FMR / RR / PIR (% , 1 decimal) of ``results/<card>/<name>/occlusion-0.00/``
    into the entry's ``metrics.<card>``, after checking that evaluation used this file."""
    zoo = load_zoo(manifest)
    if name not in zoo:
        raise ZooError(f"{manifest}: no model {name!r}")
    e = zoo[name]
    metrics = dict(e.metrics)
    for card in cards:
        folder = results / card / name / "occlusion-0.00"
        found = sorted(folder.glob("eval-*/summary.json"))
        if len(found) != 1:
            raise ZooError(f"{folder}: {'no evaluation' if not found else f'{len(found)} evaluations'} "
                           f"(expected one; `i2pbench results eval {card} --row {name}` makes it)")
        s = json.loads(found[0].read_text(encoding="utf-8"))
        sha = (s.get("matcher") or {}).get("checkpoint_sha256")
        if sha != e.sha256:
            raise ZooError(f"{found[0]}: evaluated another file (sha256 {str(sha)[:12]}..., the zoo's is "
                           f"{e.sha256[:12]}...); re-evaluate with `i2pbench results eval {card} --row {name}`")
        mean = s.get("mean") or {}
        # PIR is a patch-level metric: a matcher without patches (the baselines) has none (null)
        have = [k for k in _METRICS if not (k == "pir" and mean.get(k) is None)]
        if any(not isinstance(mean.get(k), (int, float)) or not math.isfinite(mean[k]) for k in have):
            raise ZooError(f"{found[0]}: no finite mean {'/'.join(have)}")
        metrics[card] = {k: round(100 * mean[k], 1) for k in have}
    entry = {f: getattr(e, f) for f in ("name", "file", "sha256", "matcher", "preset", "trained_on", "steps",
                                        "cpu_hours", "experiment", "note")}
    entry |= {"metrics": metrics, "default_for": list(e.default_for)}
    write_entry(manifest, entry, replace=True)
    return metrics


def ship_arms(exp: Experiment, manifest: Path, replace: bool = False, echo=print) -> tuple[list[str], list[str]]:
    """Ship every finished arm's model under its ``ship`` name (``i2pbench zoo ship``); returns the
    names shipped and the ones left (not trained here, not finished, or listed already)."""
    shipped, left = [], []
    try:   # the zoo records the experiment file as the repository names it
        source = exp.source.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        source = exp.source
    for arm in exp.arms:
        for seed, name in arm.shipped_models():
            run = arm.run_dir(exp.root, seed)
            # the zoo first: a model shipped on another machine has no run folder here
            if name in load_zoo(manifest) and not replace:
                echo(f"{name}: listed in {manifest} already; not shipped (--replace rewrites it)")
                left.append(name)
                continue
            done = trained_steps(run)
            if done < arm.max_steps:
                echo(f"{name}: {run} " + (f"is at step {done:,} of {arm.max_steps:,}" if done else "has no model yet")
                     + "; not shipped")
                left.append(name)
                continue
            try:
                e = ship_run(run, name, manifest, experiment=f"{source}#{run.name}", note=arm.ship_note or None,
                             replace=replace)
            except ZooError as exc:
                raise ExperimentError(f"arm {arm.name!r}: {exc}") from None
            echo(f"{name}: shipped {run} ({e['steps']:,} steps, {e['cpu_hours']:.2f} CPU h, "
                 f"sha256 {e['sha256'][:12]}...)")
            shipped.append(name)
    return shipped, left
