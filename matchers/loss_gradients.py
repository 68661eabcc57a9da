"""Which loss term steers a training run? The gradient of each term on each part of the model.

    python -m i2pbench_matchers.loss_gradients --run runs/baselines-7scenes-mini/predator-2d3d-s1 \
        [--samples 4] [--threads 1]

``--run`` is a training run folder (``i2pbench train ... --out RUN``): its ``run.json`` names the
trainer, data, preset and parameters, its ``checkpoint.pt`` holds the weights at the latest
checkpoint step. For ``--samples`` of the run's train samples (the task's own sampling, seeded
by the sample number) the probe computes every loss term the trainer reports that carries a
gradient (each as logged, before its weight or gate in the sum), and prints, per top-level part
of the model (``img_backbone``, ``pcd_backbone``, ``bottleneck``, heads ...), the norm of each term's gradient on that part's parameters (mean over
the samples) and the cosine between each term's gradient and the first term's. Adam rescales
every parameter's step by its gradient's running size, so where a term's gradient is the larger
on a shared part, that term, not its weight in the sum, decides the direction the part moves.
Nothing is written; the run is not changed.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from i2pbench.files import load_torch_file
from i2pbench.training import config_mismatch, trainer_task


def task_of_run(run: Path):
    """The training task a run folder was trained with, its model at the checkpoint step, and that step.

    Raises:
        FileNotFoundError: no run.json / checkpoint.pt in ``run``. ValueError: the checkpoint's
        configuration is not the one the task rebuilt from run.json (another data folder, say).
    """
    meta_file, ck_file = run / "run.json", run / "checkpoint.pt"
    for f in (meta_file, ck_file):
        if not f.is_file():
            raise FileNotFoundError(f"{f}: missing (is {run} a training run folder?)")
    meta = json.loads(meta_file.read_text())
    cfg = meta["config"]
    task_cls = trainer_task(meta["task"])
    fields = dict(cfg.get("model", {})) | dict(cfg.get("loss", {})) | dict(cfg.get("sample", {}))
    # the preset's values, as config() records them: pass only what differs
    base = task_cls.preset_config(cfg["preset"]).to_dict() | asdict(task_cls.loss_config_cls())
    params = {k: v for k, v in fields.items() if base.get(k, object()) != v}
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    if cfg.get("init"):
        params["init"] = cfg["init"]   # recorded only; the weights come from the checkpoint
    if cfg.get("mix"):
        params["mix"] = [f"{m['data']}:{m['weight']}" for m in cfg["mix"]]
    task = task_cls(cfg["data"], cfg["preset"], params)
    ckpt = load_torch_file(ck_file, what="training checkpoint")   # weights-only
    why = config_mismatch(ckpt.get("config"), task.config(), getattr(task, "legacy_config_values", None))
    if why:
        raise ValueError(f"{ck_file}: the task rebuilt from {meta_file} differs from the checkpoint's ({why})")
    task.load_state(ckpt["state"])
    model = task.build_model()
    model.load_state_dict(ckpt["model"])
    return task, model.train(), int(ckpt["step"])


def term_gradients(task, model, samples: int) -> tuple[list[str], dict[str, np.ndarray]]:
    """(terms, {part: (samples, terms, 2) array of [gradient norm, cosine with the first term]})."""
    parts = {name: [p for p in child.parameters() if p.requires_grad] for name, child in model.named_children()}
    parts = {k: v for k, v in parts.items() if v}
    n = task.train_size()
    terms: list[str] = []
    out: dict[str, list] = {k: [] for k in parts}
    for k in range(samples):
        batch = task.sample((k * max(1, n // samples)) % n, 1000 + k)
        feats = model(*task.forward_inputs(batch, "cpu"))
        values = task.loss(feats, batch, torch.Generator().manual_seed(k))
        names = [t for t, v in values.items() if t != "loss" and torch.is_tensor(v) and v.requires_grad]
        terms = terms or names
        for part, params in parts.items():
            flat = []
            for t in terms:
                v = values.get(t)
                if not (torch.is_tensor(v) and v.requires_grad):   # this sample skipped the term
                    flat.append(torch.zeros(sum(p.numel() for p in params)))
                    continue
                grads = torch.autograd.grad(v, params, retain_graph=True, allow_unused=True)
                flat.append(torch.cat([(g if g is not None else torch.zeros_like(p)).flatten()
                                       for g, p in zip(grads, params)]))
            first = flat[0]
            out[part].append([[float(g.norm()), float(g @ first / (g.norm() * first.norm() + 1e-12))] for g in flat])
    return terms, {k: np.asarray(v) for k, v in out.items()}


def markdown(terms: list[str], grads: dict[str, np.ndarray]) -> str:
    head = "| part | " + " | ".join(f"\\|g\\| {t}" for t in terms) + " | " + \
        " | ".join(f"cos({t}, {terms[0]})" for t in terms[1:]) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(terms) - 1)]
    for part, g in grads.items():
        mean = g.mean(0)
        lines.append(f"| {part} | " + " | ".join(f"{x:.4f}" for x in mean[:, 0]) + " | "
                     + " | ".join(f"{x:+.2f}" for x in mean[1:, 1]) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, type=Path, help="a training run folder (run.json, checkpoint.pt)")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    if a.samples < 1:
        ap.error("--samples must be >= 1")
    torch.set_num_threads(a.threads)
    try:
        task, model, step = task_of_run(a.run)
    except (FileNotFoundError, ValueError, LookupError) as exc:   # LookupError: KeyError of a bad run.json too
        ap.exit(2, f"error: {exc}\n")
    terms, grads = term_gradients(task, model, a.samples)
    print(f"{a.run}: {type(task).name} at step {step}, mean over {a.samples} train samples\n")
    print(markdown(terms, grads))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
