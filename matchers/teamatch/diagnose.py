"""Does the regulariser have a signal? Diagnostics of TeaMatch's terms on a trained teacher.

    python -m i2pbench_matchers.teamatch.diagnose --checkpoint checkpoints/teacher-cpu-synthetic.pt \
        --data data/synthetic --samples 3 [--ablation reading=literal] [--param k=v ...]

For each of ``--samples`` train samples (the training task's own sampling, seeded): the number of
candidates and the share of them lying in ground-truth patch pairs (100 % when the GT pairs are
added, as the literal reading does; for the teacher's own pairs, its coarse precision), the probe
target's variance, probe R^2
(1 - L_corr / var(Y_meta)), the spread of p, SoftIR beside the mean q (the SoftIR of a probe with no
preference), each term's value, and the norm of each term's gradient on the teacher's parameters
(a term whose gradient on the teacher is ~0 cannot change the teacher). The heads (phi, probes)
are freshly initialised here, as at the start of fine-tuning, so R^2 says how well untrained
probes transfer from the teach to the meta split (negative: worse than the mean). Prints a
markdown table.
"""

from __future__ import annotations

import argparse

import torch

from .candidates import training_candidates
from .task import TeaMatchTask
from .teachability import teach_losses

TERMS = ("teach_corr", "teach_inlier", "teach_pose")


def diagnose(checkpoint: str, data: str, samples: int, params: dict, threads: int = 2) -> list[dict]:
    torch.set_num_threads(threads)
    task = TeaMatchTask(data, "cpu", dict(params, init=checkpoint))
    task.load_state(task.prepare_state())
    torch.manual_seed(0)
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
        row = {"sample": index, "candidates": int(len(cand["pix"]))}
        gt = batch["gt"]
        n_c = feats["pcd_feats_c"].shape[0]
        gt_keys = set((gt["node_img"] * n_c + gt["node_pcd"]).tolist())
        cand_keys = (cand["img_node"] * n_c + cand["pcd_node"]).tolist()
        row["in_gt_pair_share"] = sum(c in gt_keys for c in cand_keys) / max(1, len(cand_keys))
        for key in ("diag_target_var", "diag_r2", "diag_p_std", "diag_softir", "diag_mean_q"):
            row[key[5:]] = float(out[key])
        for term in TERMS:
            if term in out:
                row[term[6:]] = float(out[term].detach())
                grads = torch.autograd.grad(out[term], teacher_params, retain_graph=True, allow_unused=True)
                row[f"grad_{term[6:]}"] = float(torch.sqrt(sum((g ** 2).sum() for g in grads if g is not None)))
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--ablation", default=None, help="e.g. reading=literal")
    ap.add_argument("--param", action="append", default=[], help="TeaMatchConfig field k=v")
    a = ap.parse_args(argv)
    params = dict(p.split("=", 1) for p in a.param)
    if a.ablation:
        params["ablation"] = a.ablation
    rows = diagnose(a.checkpoint, a.data, a.samples, params, a.threads)
    keys = ["sample", "candidates", "in_gt_pair_share", "target_var", "r2", "p_std", "softir", "mean_q",
            "corr", "inlier", "pose", "grad_corr", "grad_inlier", "grad_pose"]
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
