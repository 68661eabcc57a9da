"""The training loop shared by every trainable matcher (``i2pbench train NAME``).

A matcher ships a *task* (registered under the ``i2pbench.trainers`` entry-point group) that knows
its model, its samples and its loss; this module owns everything else, the same for all of them:

- deterministic data: epoch e visits the train pairs in ``permutation(seed, e)``; the sample of a
  step (augmentation included) and the loss's random draws depend only on (seed, epoch, step, pair,
  rank), never on worker scheduling, so ``--resume`` continues bit-for-bit;
- Adam + per-epoch step decay, checkpoints (model, optimiser, scheduler, step, epoch, task config
  and state such as neighbour limits, seeds) written atomically every ``checkpoint_every`` steps and
  at each epoch end; ``train_log.csv`` one row per step with every loss term; ``val.csv`` the
  harness metrics (IR / FMR / RR, PIR when the matcher predicts patches) on a validation subset;
- ``torchrun`` / multi-machine: WORLD_SIZE > 1 selects DistributedDataParallel (gloo on CPU, nccl
  on CUDA); the ``batch`` samples of a step are split over the ranks, so a run with ``batch`` B on
  R processes follows the same trajectory as one process with ``batch`` B (up to float reduction
  order);
- a sample that fails to load, or a non-finite gradient, skips that update and is counted in the
  log, never stopping the run;
- ``precision = "bf16"``: the model's forward runs under bfloat16 autocast (float32 master weights,
  optimiser state and loss; the features are cast back to float32 before the loss), for CPUs with
  AMX / AVX512-BF16 and for GPUs; ``fp32`` (default) is the reference arithmetic;
- ``time_budget_s``: stop cleanly after this much wall-clock time (checkpoint and ``model.pt`` at
  the step reached), so a long run proceeds in chunks: rerun the same command with ``--resume``;
  a SIGINT / SIGTERM (Ctrl-C, ``kill``, a batch system's stop) does the same at the end of the
  step in progress, so a stopped run loses no finished step (a second signal stops at once);
  ``snapshot_every``: keep ``snapshots/model-stepNNNNNN.pt`` exports along the way (scaling curves).

Task interface (duck-typed)::

    name: str
    config() -> dict                      # stored in checkpoints; resume refuses a different one
    build_model() -> nn.Module            # forward(*inputs) -> feature dict (DDP wraps forward)
    prepare_state() -> dict               # e.g. calibrated neighbour limits (called once, rank 0)
    load_state(state: dict)
    train_size() -> int
    sample(index: int, seed: int) -> batch   # picklable; runs in a DataLoader worker
    forward_inputs(batch) -> tuple        # the arguments of model.forward
    loss(features, batch, generator) -> dict[str, Tensor]   # 'loss' plus named terms
    validate(model, pairs: int) -> dict[str, float]          # harness metrics on validation pairs
    export(model) -> dict                 # the inference checkpoint (no optimiser)
    initialize(model)                     # optional: once for a fresh run (e.g. --init weights)
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np
import torch

from .console import progress_bar
from .files import atomic_write_bytes, atomic_write_json, atomic_write_text, file_sha256, load_torch_file
from .loader import stable_seed

GROUP = "i2pbench.trainers"


def trainer_task(name: str):
    eps = {ep.name: ep for ep in entry_points(group=GROUP)}
    if name not in eps:
        raise LookupError(f"no trainable matcher {name!r} (registered: {', '.join(sorted(eps)) or 'none'})")
    return eps[name].load()


@dataclass
class TrainSettings:
    """Optimisation and bookkeeping settings (the task preset supplies defaults)."""

    max_steps: int = 0                  # 0 = epochs * steps per epoch
    epochs: int = 20
    batch: int = 1                      # samples per update, over all ranks
    lr: float = 1e-4
    weight_decay: float = 1e-6
    lr_decay: float = 0.95              # per epoch
    seed: int = 7351
    checkpoint_every: int = 50          # steps (and always at an epoch end)
    val_every_epochs: int = 1
    val_pairs: int = 8
    workers: int = 1                    # DataLoader processes building samples ahead (0 = inline)
    threads: int = 0                    # torch threads (0 = torch's default)
    precision: str = "fp32"             # fp32 (reference) or bf16 (autocast forward, float32 weights)
    time_budget_s: float = 0.0          # stop (checkpoint + export) after this wall time; 0 = none
    snapshot_every: int = 0             # also export snapshots/model-stepNNNNNN.pt every N steps; 0 = none
    warmup_steps: int = 0               # linear learning-rate warm-up over the first N steps; 0 = none (reference)
    grad_clip: float = 0.0              # scale the update's gradient down to this global L2 norm; 0 = none (reference)

    def __post_init__(self):
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        if self.time_budget_s < 0 or not math.isfinite(self.time_budget_s):
            raise ValueError(f"time budget must be a finite number >= 0, got {self.time_budget_s}")
        if self.warmup_steps < 0:
            raise ValueError(f"warm-up steps must be >= 0, got {self.warmup_steps}")
        if not (self.grad_clip >= 0 and math.isfinite(self.grad_clip)):
            raise ValueError(f"gradient clip must be a finite norm >= 0, got {self.grad_clip}")


def warmup_factor(step: int, warmup_steps: int) -> float:
    """Learning-rate factor of update ``step`` (0-based): (step + 1) / N over the first N updates, then 1.

    Why an option: from the reference initialisation, Adam at the full rate collapses every pixel
    and point feature onto one direction per modality within ~10 updates, and the fine recall sits at
    chance for ~200 steps (reports/teacher_cpu.md); lower rates collapse less, so ramping the rate
    up is the first remedy the curves point to. The per-epoch decay applies on top, unchanged.
    """
    return 1.0 if warmup_steps <= 0 or step >= warmup_steps else (step + 1) / warmup_steps


def gradient_norm(model: torch.nn.Module) -> float:
    """Global L2 norm of the model's gradients (inf / nan when one is not finite), logged every step
    as ``grad_norm`` before any clipping: a loss term whose gradient explodes shows here first."""
    norms = [p.grad.detach().norm(2, dtype=torch.float64) for p in model.parameters() if p.grad is not None]
    return float(torch.stack(norms).norm(2)) if norms else 0.0


PRECISIONS = ("fp32", "bf16")


def autocast(precision: str, device: torch.device | str):
    """The forward's arithmetic context: nothing for ``fp32``, bfloat16 autocast for ``bf16``."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision == "bf16":
        return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
    raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")


BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")   # /proc/cpuinfo flags of native bfloat16 arithmetic


def cpu_has_native_bf16(cpuinfo: str | None = None) -> bool | None:
    """Whether this CPU does bfloat16 arithmetic in hardware (AVX512-BF16 or AMX), read from the
    ``flags`` lines of ``/proc/cpuinfo`` (or the text given); None where that file does not exist.

    Why it matters: without those units oneDNN emulates bfloat16, and ``--precision bf16`` is
    several times slower than fp32 instead of faster (measured on an AVX2-only AMD EPYC, 2 threads:
    16-21 s per synthetic-train step under bf16 against 2.2-2.5 s under fp32; reports/teacher_cpu.md)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return None
    flags = {f for line in cpuinfo.splitlines() if line.startswith("flags") for f in line.partition(":")[2].split()}
    if not flags:
        return None
    return any(f in flags for f in BF16_CPU_FLAGS)


def bf16_speed_warning(precision: str, device: torch.device | str, cpuinfo: str | None = None) -> str | None:
    """The warning to print for ``precision`` on ``device``, or None: only ``bf16`` on a CPU known
    to lack bfloat16 units warns (the run goes on: a resumed bf16 run keeps its arithmetic)."""
    if precision != "bf16" or torch.device(device).type != "cpu" or cpu_has_native_bf16(cpuinfo) is not False:
        return None
    return ("warning: --precision bf16 on a CPU without bfloat16 units (no " + " / ".join(BF16_CPU_FLAGS)
            + " in /proc/cpuinfo): autocast is emulated and runs several times slower than fp32; "
              "start new runs with --precision fp32 on this machine")


def prepare_for_precision(model: torch.nn.Module, precision: str) -> None:
    """For ``bf16``: modules with a faster reduced-precision layout switch to it (the teacher's
    image backbone goes channels-last through its ``set_channels_last``); values, parameters and
    state-dict keys are unchanged."""
    if precision != "bf16":
        return
    for m in model.modules():
        if hasattr(m, "set_channels_last"):
            m.set_channels_last(True)


def to_float32(obj):
    """Floating tensors of a (nested) dict / list / tuple cast to float32; the loss runs in float32."""
    if isinstance(obj, torch.Tensor):
        return obj.float() if obj.is_floating_point() and obj.dtype != torch.float32 else obj
    if isinstance(obj, dict):
        return {k: to_float32(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_float32(v) for v in obj)
    return obj


@contextlib.contextmanager
def stop_requests(signals: tuple = (signal.SIGINT, signal.SIGTERM)):
    """Turn the first of ``signals`` into a request that the loop reads at the end of a step.

    Yields a dict whose ``"signal"`` is None until a signal arrives, then its number. A second
    signal restores the previous handler and re-raises, so a stuck step can still be interrupted.
    Outside the main thread (where Python cannot install handlers) nothing is installed.
    """
    box = {"signal": None}
    if threading.current_thread() is not threading.main_thread():
        yield box
        return
    previous = {}

    def handler(signum, frame):
        if box["signal"] is not None:
            signal.signal(signum, previous[signum])
            signal.raise_signal(signum)
            return
        box["signal"] = signum

    for s in signals:
        previous[s] = signal.signal(s, handler)
    try:
        yield box
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def config_mismatch(saved: dict | None, now: dict, legacy: dict | None = None) -> str | None:
    """None when a checkpoint's configuration ``saved`` is the run's ``now``; else why not (the
    settings that differ, and for a setting the checkpoint predates, the value to resume with).

    ``legacy`` is the task's ``legacy_config_values``: {(section, key): value} for settings added
    after runs were saved without them, with the value that reproduces how those runs trained; a
    checkpoint lacking one resumes when the setting is at that value."""
    if saved == now:
        return None
    if not isinstance(saved, dict):
        return "the checkpoint holds no configuration"
    now = {k: dict(v) if isinstance(v, dict) else v for k, v in now.items()}
    hints = []
    for (section, key), value in (legacy or {}).items():
        old, new = saved.get(section), now.get(section)
        if isinstance(old, dict) and isinstance(new, dict) and key not in old and key in new:
            if new[key] == value:
                del new[key]
            else:
                hints.append(f"it predates {key}: resume with --param {key}={value}")
    if saved == now:
        return None
    diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
    return "; ".join([f"settings that differ: {', '.join(diff)}"] + hints)


class _StepSamples(torch.utils.data.Dataset):
    """The samples of steps [start, end) for one rank, in order (one item = one sample)."""

    def __init__(self, task, plan: list[tuple[int, int, int]]):
        self.task, self.plan = task, plan

    def __len__(self):
        return len(self.plan)

    def __getitem__(self, i):
        step, index, seed = self.plan[i]
        try:
            return step, self.task.sample(index, seed), None, seed
        except Exception as exc:  # a bad pair: counted and skipped by the loop
            return step, None, f"{type(exc).__name__}: {exc}", seed


def _collate(items):
    return items


class Trainer:
    """Runs (or resumes) one training run into ``out``.

    Files: ``out/checkpoint.pt`` (latest, full state), ``out/model.pt`` (inference export),
    ``out/snapshots/model-stepNNNNNN.pt`` (exports every ``snapshot_every`` steps),
    ``out/train_log.csv``, ``out/val.csv``, ``out/run.json`` (task config and settings).
    """

    def __init__(self, task, out: str | Path, settings: TrainSettings, show_progress: bool = True):
        self.task, self.out, self.s = task, Path(out), settings
        self.show_progress = show_progress
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.device = torch.device("cpu")

    # -- distributed --------------------------------------------------------------------------
    def _init_distributed(self):
        if self.world <= 1:
            return
        import torch.distributed as dist

        if torch.cuda.is_available():
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            self.device = torch.device("cuda", local)
            backend = "nccl"
        else:
            backend = "gloo"
        if not dist.is_initialized():
            dist.init_process_group(backend)
        if self.s.batch % self.world:
            raise ValueError(f"--batch {self.s.batch} must be a multiple of the {self.world} processes")

    def _all_mean(self, values: torch.Tensor) -> torch.Tensor:
        if self.world <= 1:
            return values
        import torch.distributed as dist

        values = values.to(self.device)
        dist.all_reduce(values)
        return values.cpu() / self.world

    # -- bookkeeping ---------------------------------------------------------------------------
    def steps_per_epoch(self) -> int:
        return max(1, math.ceil(self.task.train_size() / self.s.batch))

    def total_steps(self) -> int:
        return self.s.max_steps or self.s.epochs * self.steps_per_epoch()

    def plan(self, start: int, end: int) -> list[tuple[int, int, int]]:
        """(step, pair index, sample seed) of this rank's samples for steps [start, end)."""
        n, spe, b = self.task.train_size(), self.steps_per_epoch(), self.s.batch
        out, orders = [], {}
        for step in range(start, end):
            epoch, k = divmod(step, spe)
            if epoch not in orders:
                orders[epoch] = np.random.default_rng([self.s.seed, epoch]).permutation(n)
            order = orders[epoch]
            for j in range(self.rank, b, self.world):
                idx = int(order[(k * b + j) % n])
                out.append((step, idx, stable_seed("sample", self.s.seed, epoch, step, j)))
        return out

    def _save_checkpoint(self, model, opt, sched, step: int, log_rows: int):
        ckpt = {"format": "i2pbench-train-1", "task": self.task.name, "config": self.task.config(),
                "state": self.task_state, "settings": asdict(self.s), "step": step,
                "epoch": step // self.steps_per_epoch(), "model": model.state_dict(),
                "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "seeds": {"train": self.s.seed},
                "log_rows": log_rows}
        buf = io.BytesIO()
        torch.save(ckpt, buf)
        atomic_write_bytes(self.out / "checkpoint.pt", buf.getvalue())

    def _export(self, model, step: int, path: Path | None = None):
        exp = self.task.export(model) | {"trained_steps": step, "train_settings": asdict(self.s)}
        buf = io.BytesIO()
        torch.save(exp, buf)
        atomic_write_bytes(path or self.out / "model.pt", buf.getvalue())

    # -- the loop -------------------------------------------------------------------------------
    def run(self, resume: bool = False) -> dict:
        """Train from step 0 or (``resume``) from OUT/checkpoint.pt to the planned end, a time
        budget or a stop signal; returns a summary (steps, skipped samples and updates, why it
        stopped, the files)."""
        self._init_distributed()
        if self.s.threads:
            torch.set_num_threads(self.s.threads)
        ckpt = self._restore(resume)
        model, net, opt, sched, start, log_rows = self._build(ckpt)
        log_path = self.out / "train_log.csv"
        if self.rank == 0:
            self._truncate_log(log_path, log_rows)
        end = self.total_steps()
        spe = self.steps_per_epoch()
        per_rank = self.s.batch // self.world
        data = _StepSamples(self.task, self.plan(start, end))
        loader = torch.utils.data.DataLoader(data, batch_size=per_rank, shuffle=False, collate_fn=_collate,
                                             num_workers=self.s.workers,
                                             multiprocessing_context="spawn" if self.s.workers else None,
                                             persistent_workers=False, prefetch_factor=2 if self.s.workers else None)
        progress = progress_bar((self.show_progress and self.rank == 0), info=True)
        summary = {"start_step": start, "end_step": end, "skipped_samples": 0, "skipped_updates": 0}
        fields = None
        t_start = t_last = time.perf_counter()
        done = start
        with progress, stop_requests() as stop:
            bar = progress.add_task(f"train {self.task.name}", total=end, completed=start, info="")
            for items in loader if start < end else []:
                step = items[0][0]
                epoch = step // spe
                terms_sum, bad = self._accumulate(items, model, net, opt, per_rank)
                grad_norm = gradient_norm(model)
                grads_ok = math.isfinite(grad_norm)
                factor = warmup_factor(step, self.s.warmup_steps)
                if grads_ok:
                    if self.s.grad_clip:   # with the norm just measured (clip_grad_norm_ would measure it again)
                        torch.nn.utils.clip_grads_with_norm_(model.parameters(), self.s.grad_clip,
                                                             torch.tensor(grad_norm))
                    self._optimizer_step(opt, factor)
                else:
                    summary["skipped_updates"] += 1
                keys = sorted(terms_sum)
                vec = self._all_mean(torch.tensor([terms_sum[k] / per_rank for k in keys] + [float(bad)],
                                                  dtype=torch.float64))
                summary["skipped_samples"] += int(round(float(vec[-1]) * self.world))
                row = {"step": step + 1, "epoch": epoch, "lr": opt.param_groups[0]["lr"] * factor}
                row |= {k: float(v) for k, v in zip(keys, vec[:-1])}
                row |= {"grad_norm": grad_norm, "bad_samples": int(round(float(vec[-1]) * self.world)),
                        "update_skipped": int(not grads_ok),
                        "time_s": round(time.perf_counter() - t_last, 4)}
                t_last = time.perf_counter()
                if self.rank == 0:
                    fields = self._append_log(log_path, row, fields)
                log_rows += 1
                done = step + 1
                if self._after_step(model, opt, sched, done, end, epoch, log_rows):
                    t_last = time.perf_counter()   # validation ran: not part of the next step's time
                progress.update(bar, completed=done, info=f"epoch {epoch} loss {row.get('loss', float('nan')):.3f}")
                if self.world > 1:
                    import torch.distributed as dist

                    dist.barrier()
                if done < end:
                    reason = self._stop_reason(t_start, stop["signal"])
                    if reason == "time_budget":
                        summary["stopped_by_time_budget"] = True
                        break
                    if reason is not None:
                        summary["stopped_by_signal"] = signal.Signals(reason).name
                        break
        # a finished run resumed again trains nothing and keeps its files byte for byte (its
        # model.pt's sha256 is what evaluations record); a missing or stale export is redone
        if self.rank == 0 and not (done == start and self._exported_at(done)):
            self._save_checkpoint(model, opt, sched, done, log_rows)
            self._export(model, done)
        summary |= {"end_step": done, "planned_steps": end,
                    "checkpoint": str(self.out / "checkpoint.pt"), "model": str(self.out / "model.pt")}
        return summary

    def _restore(self, resume: bool) -> dict | None:
        """The checkpoint to continue from (None for a fresh run), after checking that it was
        trained with this configuration; the run's own settings (lr, seed, batch, precision, ...)
        come from it, only what may change between chunks of one run comes from the command."""
        ck_path = self.out / "checkpoint.pt"
        if not ck_path.is_file():
            return None
        if not resume:
            raise FileExistsError(f"{self.out} already holds a run; pass --resume to continue it or use another --out")
        ckpt = load_torch_file(ck_path, what="training checkpoint")   # weights-only, never code
        why = config_mismatch(ckpt.get("config"), self.task.config(), getattr(self.task, "legacy_config_values", None))
        if why:
            raise ValueError(f"{ck_path} was trained with another configuration ({why}):\n  "
                             f"{ckpt.get('config')}\nnow:\n  {self.task.config()}")
        self.s = TrainSettings(**(ckpt["settings"] | {k: getattr(self.s, k) for k in
                                                      ("max_steps", "epochs", "workers", "threads",
                                                       "val_pairs", "val_every_epochs", "time_budget_s",
                                                       "snapshot_every")}))
        return ckpt

    def _build(self, ckpt: dict | None):
        """(model, net (DDP-wrapped on several processes), optimiser, scheduler, start step, log
        rows) in the state of ``ckpt`` or fresh; makes the run folder and writes run.json."""
        warning = bf16_speed_warning(self.s.precision, self.device)
        if warning and self.rank == 0:
            print(warning, file=sys.stderr, flush=True)
        torch.manual_seed(self.s.seed)
        self.task_state = ckpt["state"] if ckpt is not None else self.task.prepare_state()
        self.task.load_state(self.task_state)
        model = self.task.build_model()
        if ckpt is None and hasattr(self.task, "initialize"):
            self.task.initialize(model)   # e.g. fine-tuning from another checkpoint (fresh runs only)
        model = model.to(self.device)
        prepare_for_precision(model, self.s.precision)
        opt = torch.optim.Adam(model.parameters(), lr=self.s.lr, weight_decay=self.s.weight_decay)
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=1, gamma=self.s.lr_decay)   # stepped per epoch
        start, log_rows = 0, 0
        if ckpt is not None:
            model.load_state_dict(ckpt["model"])
            opt.load_state_dict(ckpt["optimizer"])
            sched.load_state_dict(ckpt["scheduler"])
            start, log_rows = int(ckpt["step"]), int(ckpt["log_rows"])
        net = torch.nn.parallel.DistributedDataParallel(model) if self.world > 1 else model
        # the run folder is made only now: a run refused above (a bad --init, a configuration
        # mismatch, a failed calibration) leaves nothing behind
        self.out.mkdir(parents=True, exist_ok=True)
        if self.rank == 0:
            info = {"task": self.task.name, "config": self.task.config(), "settings": asdict(self.s),
                    "world_size": self.world, "state": self.task_state}
            info |= self._init_record(ckpt is None)
            atomic_write_json(self.out / "run.json", info)
        return model, net, opt, sched, start, log_rows

    def _init_record(self, fresh: bool) -> dict:
        """``{"init_sha256": ...}`` of the checkpoint a run started from (``config.init``), hashed when
        the run starts and carried over on resume, so the run's ancestry is checkable later (the
        path alone may name a file replaced since); {} for a run from random weights or an older
        run that did not record it."""
        init = (self.task.config() or {}).get("init")
        if not init:
            return {}
        if fresh:
            return {"init_sha256": file_sha256(init)} if Path(init).is_file() else {}
        try:
            old = json.loads((self.out / "run.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return {"init_sha256": old["init_sha256"]} if isinstance(old, dict) and "init_sha256" in old else {}

    def _accumulate(self, items, model, net, opt, per_rank: int) -> tuple[dict[str, float], int]:
        """Forward, loss and backward of this rank's samples of one step, gradients summed;
        returns the summed loss terms and the number of samples that failed to load."""
        model.train()
        opt.zero_grad(set_to_none=True)
        terms_sum: dict[str, float] = {}
        bad = 0
        for _, batch, err, sample_seed in items:
            # the loss's draws follow the sample (global slot), not the rank: R processes with
            # batch B draw exactly what one process with batch B draws
            gen = torch.Generator().manual_seed(stable_seed("loss", sample_seed))
            if batch is None:
                bad += 1
                loss = sum(p.sum() for p in model.parameters()) * 0.0  # still joins the all-reduce
                terms = {"loss": loss}
            else:
                with autocast(self.s.precision, self.device):
                    feats = net(*self.task.forward_inputs(batch, self.device))
                feats = to_float32(feats)
                terms = self.task.loss(feats, batch, gen)
                loss = terms["loss"]
            (loss / per_rank).backward()
            for k, v in terms.items():
                terms_sum[k] = terms_sum.get(k, 0.0) + float(v.detach())
        return terms_sum, bad

    @staticmethod
    def _optimizer_step(opt, factor: float) -> None:
        """One Adam update at the decay schedule's rate times the warm-up ``factor``; the rate is
        put back after the update, so the scheduler's state (and every checkpoint's) is the
        plain per-epoch decay whatever the warm-up."""
        scheduled = [g["lr"] for g in opt.param_groups]
        for g in opt.param_groups:
            g["lr"] *= factor
        opt.step()
        for g, lr in zip(opt.param_groups, scheduled):
            g["lr"] = lr

    def _after_step(self, model, opt, sched, done: int, end: int, epoch: int, log_rows: int) -> bool:
        """The epoch's decay, checkpoints, snapshots and validation after step ``done``; True when
        validation ran."""
        spe = self.steps_per_epoch()
        epoch_end = done % spe == 0
        if epoch_end:
            sched.step()
        if self.rank == 0 and (epoch_end or done % self.s.checkpoint_every == 0 or done == end):
            self._save_checkpoint(model, opt, sched, done, log_rows)
        if self.rank == 0 and self.s.snapshot_every and done % self.s.snapshot_every == 0:
            self._export(model, done, self.out / "snapshots" / f"model-step{done:06d}.pt")
        if self.rank == 0 and epoch_end and (epoch + 1) % self.s.val_every_epochs == 0 and self.s.val_pairs:
            self._validate(model, done, epoch)
            return True
        return False

    def _exported_at(self, step: int) -> bool:
        """Whether OUT/model.pt exists and holds the weights of ``step`` (a readable export)."""
        try:
            return int(load_torch_file(self.out / "model.pt", what="exported model")["trained_steps"]) == step
        except Exception:   # missing, unreadable or without the field: export again
            return False

    def _stop_reason(self, t_start: float, signalled: int | None) -> int | str | None:
        """The signal number that asked to stop, "time_budget", or None (go on). All ranks stop at
        the same step: rank 0's signal and clock decide (under torchrun every rank gets the
        signal, but not at the same step), and every rank gets rank 0's signal number."""
        spent = bool(self.s.time_budget_s) and time.perf_counter() - t_start >= self.s.time_budget_s
        code = torch.tensor([float(signalled) if signalled is not None else -1.0 if spent else 0.0])
        if self.world > 1:
            import torch.distributed as dist

            dist.broadcast(code, 0)
        code = int(code.item())
        return code if code > 0 else "time_budget" if code == -1 else None

    def _validate(self, model, step: int, epoch: int):
        model.eval()
        t0 = time.perf_counter()
        metrics = self.task.validate(model, self.s.val_pairs)
        row = {"step": step, "epoch": epoch} | metrics | {"time_s": round(time.perf_counter() - t0, 2)}
        path = self.out / "val.csv"
        new = not path.is_file()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        model.train()

    @staticmethod
    def _truncate_log(path: Path, rows: int):
        """Drop log rows written after the checkpoint being resumed (they are recomputed)."""
        if not path.is_file():
            return
        lines = path.read_text().splitlines(keepends=True)
        if len(lines) > rows + 1:
            atomic_write_text(path, "".join(lines[: rows + 1]))   # a kill here keeps the old log whole
        val = path.parent / "val.csv"
        if val.is_file() and rows:
            # validation rows after the resumed step are redone too
            vl = val.read_text().splitlines(keepends=True)
            keep = [vl[0]] + [ln for ln in vl[1:] if int(ln.split(",")[0]) <= rows]
            atomic_write_text(val, "".join(keep))

    @staticmethod
    def _append_log(path: Path, row: dict, fields):
        """Append one row; a term seen for the first time (e.g. a loss part that was skipped on
        the first steps) extends the header and the file is rewritten with empty cells before it."""
        new = not path.is_file() or path.stat().st_size == 0
        if fields is None:
            fields = list(row) if new else path.read_text().splitlines()[0].split(",")
        extra = [k for k in row if k not in fields]
        if extra and not new:
            with open(path, newline="") as fh:
                old = list(csv.DictReader(fh))
            fields = fields + extra
            with open(path, "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=fields)
                w.writeheader()
                w.writerows(old)
        elif extra:
            fields = fields + extra
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
        return fields


def read_log(path: str | Path) -> list[dict]:
    with open(path) as fh:
        return [{k: float(v) if v not in ("", None) else float("nan") for k, v in r.items()} for r in csv.DictReader(fh)]

