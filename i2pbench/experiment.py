"""Experiments as files: ``experiments/*.toml`` run by ``i2pbench experiment run FILE``.

An experiment names its arms (a trainer, its data, preset, parameters, seeds and step budget),
how each trained model is evaluated, and the report that sets the arms side by side::

    name = "7scenes-mini-scratch"
    description = "teacher and TeaMatch from scratch at one budget"

    [[arm]]
    name = "teacher"                 # runs/<experiment>/<arm>-s<seed>/ (the training run)
    trainer = "teacher"              # an i2pbench.trainers entry (i2pbench train NAME)
    data = "data/7scenes-mini"
    seeds = [1, 2, 3]
    max_steps = 3654
    init = ""                        # "", a file, a zoo name, or "arm:NAME" (that arm's model of the same seed)
    params = { photometric = 0.5 }   # --param key=value
    settings = { precision = "bf16", threads = 1, workers = 0, val_pairs = 0 }   # other train options
    matcher = "teacher"              # the matcher that evaluates the model (default: the trainer's name)
    ablation = ""                    # a named ablation of the trainer, or "*": one arm per name the
                                     # trainer declares (its `ablations`), named <arm>-<ablation>
    ship = "teacher-cpu-7scenes-mini-s{seed}"   # optional: the zoo name `experiment ship` gives its
                                     # model (with {seed}: every seed's; without: the first seed's)
    ship_note = "..."                # optional: the zoo entry's note

    mix = ["data/synthetic-train:2"] # more train folders drawn with `data`'s (--mix FOLDER[:WEIGHT])

    [evaluation]
    data = "data/7scenes-mini"       # default: the first arm's data; a list = every card, each in
                                     # eval/<folder name>/ and report/<folder name>/
    occlusion = [0.2, 0.4, 0.6]      # 0 is always included
    ransac_seeds = 1

    [report]
    delta_against = "teacher"        # optional: table_delta.tex against this arm
    published = true                 # optional: the paper's rows beside (`report --reported`)

Every step is a command of its own (``i2pbench train ... --resume``, ``i2pbench eval``,
``i2pbench report``), so a killed experiment continues where it stopped when run again: a
finished training is recognised by its ``model.pt`` (trained to ``max_steps``), evaluations
resume from their cached predictions. ``--time-budget`` bounds the training minutes of one
invocation; ``--parallel N`` trains up to N arms at once (give each ``threads = 1`` on a
two-core machine); ``--arm NAME`` (repeatable) runs only the named arms. Ablation names are
checked by the trainer itself (``--ablation``). ``i2pbench experiment ship FILE`` ships every
finished arm that names a ``ship`` model into the zoo (``i2pbench zoo ship``,
:func:`i2pbench.zoo_ship.ship_arms`); ``i2pbench experiment
status FILE`` says where each arm stands (:mod:`i2pbench.experiment_status`).
"""

from __future__ import annotations

import contextlib
import re
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import tomllib

_TOP = {"name", "description", "arm", "evaluation", "report"}
_ARM = {"name", "trainer", "data", "preset", "seeds", "max_steps", "init", "params", "settings", "matcher", "ablation",
        "mix", "ship", "ship_note"}
# train options an arm may set under `settings` (the CLI flag is the key with - for _)
_SETTINGS = {"lr", "batch", "precision", "threads", "workers", "val_pairs", "val_every", "checkpoint_every",
             "warmup_steps", "grad_clip", "epochs", "snapshot_every", "scratch"}
_EVAL = {"data", "occlusion", "ransac_seeds", "solver", "split"}
_REPORT = {"delta_against", "published"}


class ExperimentError(ValueError):
    pass


@dataclass
class Arm:
    name: str
    trainer: str
    data: str
    seeds: list[int]
    max_steps: int
    preset: str = "cpu"
    init: str = ""
    params: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    matcher: str = ""
    ablation: str = ""
    mix: list = field(default_factory=list)
    ship: str = ""
    ship_note: str = ""

    def run_dir(self, root: Path, seed: int) -> Path:
        return root / f"{self.name}-s{seed}"

    def shipped_models(self) -> list[tuple[int, str]]:
        """(seed, zoo name) of the models ``experiment ship`` ships: every seed when the name has
        ``{seed}``, else the first seed's."""
        if not self.ship:
            return []
        if "{seed}" in self.ship:
            return [(seed, self.ship.replace("{seed}", str(seed))) for seed in self.seeds]
        return [(self.seeds[0], self.ship)]


@dataclass
class Experiment:
    name: str
    description: str
    arms: list[Arm]
    evaluation: dict
    report: dict
    source: Path

    @property
    def root(self) -> Path:
        return Path("runs") / self.name


def _check_keys(where: str, got: dict, allowed: set[str]) -> None:
    unknown = sorted(set(got) - allowed)
    if unknown:
        import difflib

        hints = [f"{k} (did you mean {m[0]}?)" if (m := difflib.get_close_matches(k, sorted(allowed), 1)) else k
                 for k in unknown]
        raise ExperimentError(f"{where}: unknown key(s) {', '.join(hints)}; known: {', '.join(sorted(allowed))}")


def load_experiment(path: str | Path) -> Experiment:
    """Parse and check an experiment file (unknown keys, missing fields, wrong types, arm references)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ExperimentError(f"{path}: no such experiment file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ExperimentError(f"{path}: {exc}") from None
    _check_keys(str(path), data, _TOP)
    if not isinstance(data.get("name"), str) or not data["name"] or "/" in data["name"] or ".." in data["name"]:
        raise ExperimentError(f"{path}: `name` must be a plain folder name (runs/<name>/)")
    arms = []
    for i, row in enumerate(data.get("arm", []), 1):
        where = f"{path}: arm #{i}"
        _check_keys(where, row, _ARM)
        for key in ("name", "trainer", "data", "seeds", "max_steps"):
            if key not in row:
                raise ExperimentError(f"{where}: missing `{key}`")
        if not (isinstance(row["seeds"], list) and row["seeds"] and all(isinstance(s, int) for s in row["seeds"])):
            raise ExperimentError(f"{where}: `seeds` must be a non-empty list of integers")
        if not isinstance(row["max_steps"], int) or row["max_steps"] <= 0:
            raise ExperimentError(f"{where}: `max_steps` must be a positive integer")
        _check_keys(f"{where} settings", row.get("settings", {}), _SETTINGS)
        mix = row.get("mix", [])
        if not (isinstance(mix, list) and all(isinstance(m, str) and m for m in mix)):
            raise ExperimentError(f"{where}: `mix` must be a list of \"FOLDER[:WEIGHT]\" strings")
        for key in ("ship", "ship_note"):
            if not isinstance(row.get(key, ""), str):
                raise ExperimentError(f"{where}: `{key}` must be a string")
        if row.get("ship"):
            if row.get("ablation") == "*":
                raise ExperimentError(f"{where}: `ship` names one model; an ablation = \"*\" arm makes several")
            probe = row["ship"].replace("{seed}", "1")
            if not re.fullmatch(r"[a-z0-9][a-z0-9.-]*", probe) or not probe.startswith(row["trainer"] + "-"):
                raise ExperimentError(f"{where}: `ship` {row['ship']!r} must be a zoo name (lower-case letters, "
                                      f"digits, '.', '-') starting with the trainer's, {row['trainer']}-")
        if row.get("ablation") == "*":
            arms += _ablation_arms(where, row)
        else:
            arms.append(Arm(**row))
    if not arms:
        raise ExperimentError(f"{path}: no [[arm]]")
    names = [a.name for a in arms]
    if len(set(names)) != len(names):
        raise ExperimentError(f"{path}: arm names repeat ({', '.join(names)})")
    for a in arms:
        if a.init.startswith("arm:"):
            other = a.init[4:]
            if other not in names or names.index(other) >= names.index(a.name):
                raise ExperimentError(f"{path}: arm {a.name!r}: init {a.init!r} must name an earlier arm")
            src = arms[names.index(other)]
            if not set(a.seeds) <= set(src.seeds):
                raise ExperimentError(f"{path}: arm {a.name!r}: seeds {a.seeds} are not all trained by arm {other!r}")
    ev = data.get("evaluation", {})
    _check_keys(f"{path} [evaluation]", ev, _EVAL)
    cards = ev.get("data", "")
    if not (isinstance(cards, str) or (isinstance(cards, list) and cards and all(isinstance(c, str) for c in cards)
                                       and len({Path(c).name for c in cards}) == len(cards))):
        raise ExperimentError(f"{path}: [evaluation] data must be a folder or a list of folders with distinct names")
    rep = data.get("report", {})
    _check_keys(f"{path} [report]", rep, _REPORT)
    if not isinstance(rep.get("published", False), bool):
        raise ExperimentError(f"{path}: [report] published must be true or false")
    if rep.get("delta_against") and rep["delta_against"] not in names:
        raise ExperimentError(f"{path}: [report] delta_against {rep['delta_against']!r} is not an arm ({', '.join(names)})")
    return Experiment(data["name"], data.get("description", ""), arms, ev, rep, path)


def _ablation_arms(where: str, row: dict) -> list[Arm]:
    """``ablation = "*"``: one arm per ablation the trainer itself declares (never a copied list)."""
    from .training import trainer_task

    try:
        names = tuple(getattr(trainer_task(row["trainer"]), "ablations", ()))
    except LookupError as exc:
        raise ExperimentError(f"{where}: {exc}") from None
    if not names:
        raise ExperimentError(f"{where}: trainer {row['trainer']!r} declares no ablations for ablation = \"*\"")
    return [Arm(**(row | {"name": f"{row['name']}-{n.replace('=', '-')}", "ablation": n})) for n in names]


def _i2pbench() -> list[str]:
    return [sys.executable, "-m", "i2pbench.cli"]


def train_command(exp: Experiment, arm: Arm, seed: int, minutes: float = 0.0) -> list[str]:
    """The ``i2pbench train`` command of one arm and seed (resumable: --resume when a checkpoint exists)."""
    out = arm.run_dir(exp.root, seed)
    cmd = _i2pbench() + ["train", arm.trainer, "--data", arm.data, "--out", str(out), "--preset", arm.preset,
                         "--max-steps", str(arm.max_steps), "--seed", str(seed)]
    if arm.init:
        init = arm.run_dir(exp.root, seed).parent / f"{arm.init[4:]}-s{seed}" / "model.pt" \
            if arm.init.startswith("arm:") else arm.init
        cmd += ["--init", str(init)]
    for key, value in sorted(arm.params.items()):
        cmd += ["--param", f"{key}={value}"]
    if arm.ablation:
        cmd += ["--ablation", arm.ablation]
    for spec in arm.mix:
        cmd += ["--mix", spec]
    for key, value in sorted(arm.settings.items()):
        flag = key.replace("_", "-")
        if isinstance(value, bool):   # typer's --flag / --no-flag
            cmd.append(f"--{flag}" if value else f"--no-{flag}")
        else:
            cmd += [f"--{flag}", str(value)]
    if minutes > 0:
        cmd += ["--time-budget", f"{minutes:.2f}"]
    if (out / "checkpoint.pt").is_file():
        cmd.append("--resume")
    return cmd


def trained_steps(run_dir: Path) -> int:
    """Steps of the model a training run exported (0 when there is none yet)."""
    from .files import load_torch_file

    try:
        return int(load_torch_file(run_dir / "model.pt", what="exported model")["trained_steps"])
    except Exception:   # missing or partly written: not trained yet
        return 0


def eval_cards(exp: Experiment) -> list[tuple[str, Path, Path]]:
    """(data folder, evaluations folder, report folder) per evaluation card: one card uses
    ``eval/`` and ``report/``; a list of cards ``eval/<folder name>/`` and ``report/<folder name>/``."""
    data = exp.evaluation.get("data") or exp.arms[0].data
    if isinstance(data, str):
        return [(data, exp.root / "eval", exp.root / "report")]
    return [(d, exp.root / "eval" / Path(d).name, exp.root / "report" / Path(d).name) for d in data]


def eval_command(exp: Experiment, arm: Arm, seed: int, card: tuple | None = None) -> list[str]:
    ev = exp.evaluation
    data, evals, _ = card or eval_cards(exp)[0]
    occ = ",".join(f"{x:g}" for x in ev.get("occlusion", [])) or "0"
    cmd = _i2pbench() + ["eval", "--matcher", arm.matcher or arm.trainer,
                         "--checkpoint", str(arm.run_dir(exp.root, seed) / "model.pt"),
                         "--data", data, "--out", str(evals / f"{arm.name}-s{seed}"),
                         "--occlusion", occ, "--ransac-seeds", str(ev.get("ransac_seeds", 1)),
                         "--solver", ev.get("solver", "opencv"), "--split", ev.get("split", "test")]
    return cmd


def report_command(exp: Experiment, card: tuple | None = None) -> list[str]:
    _, evals, report = card or eval_cards(exp)[0]
    cmd = _i2pbench() + ["report", "--overwrite", "--out", str(report)]
    for arm in exp.arms:
        for seed in arm.seeds:
            cmd += ["--results", f"{evals / f'{arm.name}-s{seed}'}:{arm.name}"]
    if exp.report.get("delta_against"):
        cmd += ["--delta-against", exp.report["delta_against"]]
    if exp.report.get("published"):
        cmd += ["--reported"]
    return cmd


def select_arms(exp: Experiment, names: list[str]) -> Experiment:
    """The experiment restricted to the arms ``names`` (all of them when empty): they are trained,
    evaluated and reported alone, in ``runs/<experiment>/`` as always. An unknown name is refused
    with the arms there are; an arm that starts from another (``init = "arm:NAME"``) needs that arm
    selected too or already trained."""
    if not names:
        return exp
    known = [a.name for a in exp.arms]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ExperimentError(f"{exp.source}: no arm {', '.join(unknown)}; its arms: {', '.join(known)}")
    chosen = [a for a in exp.arms if a.name in names]
    by_name = {a.name: a for a in exp.arms}
    for arm in chosen:
        parent = arm.init[4:] if arm.init.startswith("arm:") else ""
        if parent and parent not in names:
            missing = [s for s in arm.seeds if trained_steps(by_name[parent].run_dir(exp.root, s)) < by_name[parent].max_steps]
            if missing:
                raise ExperimentError(f"{exp.source}: arm {arm.name} starts from arm {parent}, which is not "
                                      f"selected and not trained (seeds {missing}); add --arm {parent}")
    report = dict(exp.report)
    if report.get("delta_against") not in (None, *names):
        del report["delta_against"]   # its reference arm is not in this run's report
    return replace(exp, arms=chosen, report=report)


# exit codes of an ``i2pbench train`` stopped by SIGINT / SIGTERM at the end of a step (128 + signal;
# negative: killed by it before the handler ran): saved, not failed
_STOPPED = {130, 143, -signal.SIGINT, -signal.SIGTERM}


@contextlib.contextmanager
def _forward_stop_signals(running: list, box: dict):
    """While training: a SIGTERM / SIGINT to this process is passed on as one SIGTERM to every
    running training (each saves the step it reached and exits) and recorded in ``box``. The
    trainings run in their own sessions, so a terminal's Ctrl-C reaches them only this way,
    once (a second signal would stop a training at once, mid-step)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        box["signal"] = signal.Signals(signum).name
        for proc, _, _ in running:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def run_experiment(exp: Experiment, time_budget_min: float = 0.0, parallel: int = 1, dry_run: bool = False,
                   echo=print, train_only: bool = False) -> bool:
    """Train every arm and seed (up to ``parallel`` at once, an arm after the arm it starts from),
    then evaluate and report (``train_only``: stop after training). Returns True when everything
    is done, False when the time budget ran out or a stop signal came first (every training saved
    the step it reached: run the same command again to continue)."""
    deadline = time.monotonic() + 60.0 * time_budget_min if time_budget_min > 0 else None
    jobs = [(a, s) for a in exp.arms for s in a.seeds]

    def done(arm: Arm, seed: int) -> bool:
        return trained_steps(arm.run_dir(exp.root, seed)) >= arm.max_steps

    finished = {(a.name, s) for a, s in jobs if done(a, s)}   # read once, then kept as runs end
    # an arm's start may lie outside a selection (select_arms checked that it is trained)
    finished |= {(a.init[4:], s) for a, s in jobs if a.init.startswith("arm:")
                 and a.init[4:] not in {b.name for b in exp.arms}}

    def ready(arm: Arm, seed: int) -> bool:
        return not arm.init.startswith("arm:") or (arm.init[4:], seed) in finished

    if dry_run:
        for a, s in jobs:
            echo(shlex.join(train_command(exp, a, s)))
        for card in [] if train_only else eval_cards(exp):
            for a, s in jobs:
                echo(shlex.join(eval_command(exp, a, s, card)))
            echo(shlex.join(report_command(exp, card)))
        return True
    running: list[tuple[subprocess.Popen, Arm, int]] = []
    pending = [(a, s) for a, s in jobs if (a.name, s) not in finished]
    out_of_time = False
    stop: dict = {"signal": None}
    with _forward_stop_signals(running, stop):
        while pending or running:
            for proc, a, s in list(running):
                if proc.poll() is not None:
                    running.remove((proc, a, s))
                    if proc.returncode in _STOPPED:
                        stop["signal"] = stop["signal"] or f"exit {proc.returncode}"
                    elif proc.returncode != 0:
                        raise ExperimentError(f"training {a.name} seed {s} failed (exit {proc.returncode}); "
                                              f"see {a.run_dir(exp.root, s)}")
                    elif done(a, s):
                        finished.add((a.name, s))
                    else:
                        out_of_time = True   # stopped by its time budget: leave the rest for the next call
            left = None if deadline is None else (deadline - time.monotonic()) / 60.0
            if stop["signal"] or out_of_time or (left is not None and left < 0.5):
                out_of_time = out_of_time or not stop["signal"]
                if not running:
                    break
            else:
                for a, s in [j for j in pending if ready(*j)][:max(0, parallel - len(running))]:
                    cmd = train_command(exp, a, s, left or 0.0)
                    echo(shlex.join(cmd))
                    # its own session: a terminal's Ctrl-C reaches it once, through this process
                    running.append((subprocess.Popen(cmd, start_new_session=True), a, s))
                    pending.remove((a, s))
                if not running and pending:   # nothing can start: an arm waits on one that cannot finish
                    raise ExperimentError(f"{exp.source}: arms {[a.name for a, _ in pending]} wait on unfinished arms")
            time.sleep(1.0)
    if stop["signal"]:
        echo(f"stopped ({stop['signal']}): every training saved the step it reached; continue with the same "
             f"command (`i2pbench experiment run {exp.source}`)")
        return False
    if out_of_time:
        echo(f"time budget spent; continue with the same command (`i2pbench experiment run {exp.source}`)")
        return False
    if train_only:
        echo(f"trained; `i2pbench experiment run {exp.source}` without --train-only evaluates and reports")
        return True
    for card in eval_cards(exp):
        for cmd in [eval_command(exp, a, s, card) for a, s in jobs] + [report_command(exp, card)]:
            echo(shlex.join(cmd))
            subprocess.run(cmd, check=True)
    return True
