"""Does the regulariser have a signal? Diagnostics of TeaMatch's terms on a trained teacher.

    python -m i2pbench_matchers.teamatch.diagnose --checkpoint checkpoints/teacher-cpu-synthetic.pt \
        --data data/synthetic --samples 3 [--ablation reading=literal] [--param k=v ...]
    python -m i2pbench_matchers.teamatch.diagnose --checkpoint scratch --seed 1 --data data/7scenes-mini

``--checkpoint scratch`` diagnoses the freshly initialised teacher a from-scratch training run of
seed ``--seed`` starts from (the Trainer's seeding: the same weights as that run's step 0).

For each of ``--samples`` train samples (the training task's own sampling, seeded): the number of
candidates and the share of them lying in ground-truth patch pairs (100 % when the GT pairs are
added, as the literal reading does; for the teacher's own pairs, its coarse precision), the probe
target's variance, probe R^2
(1 - L_corr / var(Y_meta)), the spread of p, SoftIR beside the mean q (the SoftIR of a probe with no
preference), each term's value, and the norm of each term's gradient on the teacher's parameters
(a term whose gradient on the teacher is ~0 cannot change the teacher), beside the gradient norm
of the teacher's own loss (``grad_task``, coarse + fine) and of lambda_t x the teach loss as
training adds it (``grad_teach``): where ``grad_teach`` is the larger, the regulariser, not the
matching loss, steers the update (Adam rescales each parameter's step, so the weight lambda_t
only decides which gradient dominates, not how large the step is). The heads (phi, probes)
are freshly initialised here, as at the start of fine-tuning, so R^2 says how well untrained
probes transfer from the teach to the meta split (negative: worse than the mean). Prints a
markdown table.
"""

from __future__ import annotations

import argparse

import torch
from i2pbench_matchers.matr.losses import teacher_loss

from .candidates import training_candidates
from .task import TeaMatchTask
from .teachability import teach_losses

TERMS = ("teach_corr", "teach_inlier", "teach_pose")


def _grad_norm(value: torch.Tensor, params: list) -> float:
    if not value.requires_grad:   # e.g. a gated L_pose (TeaMatchConfig.pose_min_inlier_ratio)
        return 0.0
    grads = torch.autograd.grad(value, params, retain_graph=True, allow_unused=True)
    return float(torch.sqrt(sum((g ** 2).sum() for g in grads if g is not None)))


def diagnose(checkpoint: str, data: str, samples: int, params: dict, threads: int = 2,
             seed: int = 0) -> list[dict]:
    """One row per sample. ``checkpoint``: a teacher checkpoint, or ``"scratch"`` for the weights a
    from-scratch run of ``seed`` starts from (the heads are seeded with ``seed`` either way)."""
    torch.set_num_threads(threads)
    scratch = checkpoint == "scratch"
    task = TeaMatchTask(data, "cpu", dict(params, init=None if scratch else checkpoint))
    torch.manual_seed(seed)   # as the Trainer does: seed, calibrate, build
    task.load_state(task.prepare_state())
    model = task.build_model()
    task.initialize(model)
    teacher_params = [p for p in model.teacher.parameters() if p.requires_grad]
    rows = []
    n = task.train_size()
    for k in range(samples):
        index = (k * max(1, n // samples)) % n
        batch = task.sample(index, 1000 + k)
        feats = model(*task.forward_inputs(batch, "cpu"))
        gen = torch.Generator().manual_seed(k)
        cand = training_candidates(feats, batch, task.cfg, task.tm, gen)
        out = teach_losses(feats, batch, cand, model.heads, task.tm, gen)
        if not out:
            rows.append({"sample": index, "candidates": len(cand["pix"]), "skipped": True})
            continue
        task_loss = teacher_loss(feats, batch, task.loss_cfg, torch.Generator().manual_seed(k))["loss"]
        row = {"sample": index, "candidates": int(len(cand["pix"])),
               "grad_task": _grad_norm(task_loss, teacher_params),
               "grad_teach": _grad_norm(task.tm.lambda_t * out["teach"], teacher_params)}
        gt = batch["gt"]
        n_c = feats["pcd_feats_c"].shape[0]
        gt_keys = set((gt["node_img"] * n_c + gt["node_pcd"]).tolist())
        cand_keys = (cand["img_node"] * n_c + cand["pcd_node"]).tolist()
        row["in_gt_pair_share"] = sum(c in gt_keys for c in cand_keys) / max(1, len(cand_keys))
        for key in ("diag_target_var", "diag_r2", "diag_p_std", "diag_softir", "diag_mean_q"):
            row[key[5:]] = float(out[key])
        row["pose_gated"] = int(out["teach_pose_gated"]) if "teach_pose_gated" in out else ""
        row["pose_true_share"] = float(out["diag_pose_true_share"]) if "diag_pose_true_share" in out else ""
        for term in TERMS:
            if term in out:
                row[term[6:]] = float(out[term].detach())
                row[f"grad_{term[6:]}"] = _grad_norm(out[term], teacher_params)
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="a teacher checkpoint, or 'scratch'")
    ap.add_argument("--seed", type=int, default=0, help="torch seed of the weights (scratch) and heads")
    ap.add_argument("--data", required=True)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--ablation", default=None, help="e.g. reading=literal")
    ap.add_argument("--param", action="append", default=[], help="TeaMatchConfig field k=v")
    a = ap.parse_args(argv)
    params = dict(p.split("=", 1) for p in a.param)
    if a.ablation:
        params["ablation"] = a.ablation
    rows = diagnose(a.checkpoint, a.data, a.samples, params, a.threads, a.seed)
    keys = ["sample", "candidates", "in_gt_pair_share", "target_var", "r2", "p_std", "softir", "mean_q",
            "corr", "inlier", "pose", "grad_corr", "grad_inlier", "grad_pose", "grad_task", "grad_teach", "pose_true_share", "pose_gated"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        cells = []
        for k in keys:
            v = r.get(k, "")
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
