"""``i2pbench train teamatch``: teacher training plus the teachability regulariser.

L = L_task (the teacher's coarse + fine circle losses) + lambda_t * mean over modes of
(beta_1 L_corr + beta_2 L_inlier + beta_3 L_pose). Same data, logging, resume and DDP as the
teacher (it is the same Trainer); ``--init TEACHER.pt`` fine-tunes from a teacher checkpoint. The
exported ``model.pt`` holds only teacher parameters: it loads into the ``teacher`` plug-in, and
``teamatch`` is the same plug-in under its own name.
"""

from __future__ import annotations

from dataclasses import asdict, fields

import torch
import torch.nn as nn
from i2pbench_matchers.matr.model import MATR
from i2pbench_matchers.matr.teacher import TeacherMatcher
from i2pbench_matchers.matr.train_teacher import TeacherTask

from i2pbench.params import cast_fields

from .candidates import training_candidates
from .config import ABLATIONS, TeaMatchConfig
from .teachability import TeachabilityHeads, teach_losses


class TeaMatchModel(nn.Module):
    """The teacher plus the training-only heads; ``forward`` is the teacher's ``encode``."""

    def __init__(self, teacher: MATR, heads: TeachabilityHeads):
        super().__init__()
        self.teacher = teacher
        self.heads = heads
        self.cfg = teacher.cfg

    def forward(self, *inputs):
        return self.teacher.encode(*inputs)


class TeaMatchTask(TeacherTask):
    """Params: every TeacherTask parameter, every TeaMatchConfig field, ``init`` (a teacher
    checkpoint to fine-tune from) and ``ablation`` (a name of config.ABLATIONS)."""

    name = "teamatch"
    # settings added after runs were saved without them, with the value that reproduces those runs
    # (a run saved before the pose gate resumes with `--param pose_min_inlier_ratio=0`)
    legacy_config_values = {("teamatch", "pose_min_inlier_ratio"): 0.0}
    # the named ablations `--ablation` accepts (an experiment arm with ablation = "*" runs each)
    ablations = tuple(ABLATIONS)

    def __init__(self, data, preset_name: str = "cpu", params: dict | None = None):
        params = dict(params or {})
        tm_fields = {f.name: f for f in fields(TeaMatchConfig)}
        ablation = params.pop("ablation", None)
        if ablation and ablation not in ABLATIONS:
            raise ValueError(f"unknown ablation {ablation!r} (known: {', '.join(ABLATIONS)})")
        tm_params = dict(ABLATIONS[ablation]) if ablation else {}
        for k in list(params):
            if k in tm_fields:
                tm_params[k] = params.pop(k)
        super().__init__(data, preset_name, params)
        base = TeaMatchConfig()
        self.tm = cast_fields(base, tm_params).validate()
        self.ablation = ablation

    def config(self) -> dict:
        return super().config() | {"teamatch": asdict(self.tm), "ablation": self.ablation}

    def build_model(self) -> TeaMatchModel:
        teacher = MATR(self.cfg)
        heads = TeachabilityHeads(self.cfg.image_out_dim, self.cfg.hidden_dim, self.tm)
        self.model = TeaMatchModel(teacher, heads)
        return self.model

    def loss(self, feats: dict, batch: dict, generator) -> dict:
        terms = super().loss(feats, batch, generator)
        heads = self.model.heads
        keep_graph = sum(p.sum() for p in heads.parameters()) * 0.0   # heads join every update (DDP)
        teach = {}
        if self.tm.lambda_t > 0 and self.tm.loss_set():
            cand = training_candidates(feats, batch, self.cfg, self.tm, generator)
            teach = teach_losses(feats, batch, cand, heads, self.tm, generator)
            terms["candidates"] = torch.tensor(float(len(cand["pix"])))
        if teach:
            terms["loss"] = terms["loss"] + self.tm.lambda_t * teach["teach"]
            terms.update({k: v for k, v in teach.items()})
        terms["teach_skipped"] = torch.tensor(0.0 if teach or not self.tm.loss_set() or self.tm.lambda_t == 0 else 1.0)
        terms["loss"] = terms["loss"] + keep_graph
        return terms

    def validate(self, model: TeaMatchModel, pairs: int) -> dict:
        return super().validate(model.teacher, pairs)

    def export(self, model: TeaMatchModel) -> dict:
        out = super().export(model.teacher)
        out["trained_with"] = {"method": "teamatch", "teamatch": asdict(self.tm), "ablation": self.ablation,
                               "init": self.init}
        return out


class TeaMatchMatcher(TeacherMatcher):
    """A TeaMatch-trained checkpoint: exactly the teacher at inference (same modules and outputs)."""

    name = "teamatch"
    description = "2D3D-MATR trained with TeaMatch (inference = the teacher plug-in)"
