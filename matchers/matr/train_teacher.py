"""Training task of the teacher (``i2pbench train teacher``), run by :class:`i2pbench.training.Trainer`.

Samples follow docs/protocol.md section 3: the train clouds are subsampled to the preset's
``max_points_train`` (seeded per step), augmented (rotation about the centroid, translation, 2.5 mm
noise; the ground truth updated), and the pixel-point and patch ground truth is computed on the
augmented cloud. ``--param photometric=S`` adds photometric jitter of the image (not in the
reference; off by default). Neighbour limits are calibrated once on train clouds (the reference's rule) and
stored in every checkpoint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from i2pbench.loader import MixedTrainPairs, PreparedPairs, occlude, parse_mix, random_subset, stable_seed
from i2pbench.params import cast_fields, unknown_name_error

from .image_branches import load_pretrained_weights
from .inputs import build_input, photometric_jitter, view_jitter
from .losses import LossConfig, teacher_loss
from .model import MATR, preset
from .pyramid import calibrate_neighbor_limits
from .teacher import CHECKPOINT_FORMAT, TeacherMatcher, load_checkpoint

# per-preset optimisation defaults; the paper's are docs/protocol.md section 6. The CPU preset sees
# a few dozen pairs per epoch, so it decays more gently per epoch. Higher rates (3e-4, 1e-3)
# collapse every feature of a modality onto one vector within ~10 steps and stay there (see
# reports/teacher_cpu.md); 1e-4, the reference rate, escapes that plateau.
SETTINGS = {
    "paper": dict(lr=1e-4, weight_decay=1e-6, lr_decay=0.95, epochs=20, batch=1, seed=7351),
    "cpu": dict(lr=1e-4, weight_decay=1e-6, lr_decay=0.98, epochs=40, batch=1, seed=7351, checkpoint_every=50,
                val_every_epochs=5, val_pairs=6),
}


@dataclass(frozen=True)
class SampleConfig:
    """Sample-building options beyond the reference's augmentation (off by default).

    ``photometric``: strength of the photometric jitter of the query image
    (:func:`.inputs.photometric_jitter`; 0 = none, the reference; 1 = its documented ranges).
    ``rotate_deg`` / ``zoom``: the query view's geometric jitter (:func:`.inputs.view_jitter`);
    ``occlusion``: the cloud loses the points within 15 cm of random points, a ratio U(0, o) of
    them (the harness's occlusion, :func:`i2pbench.loader.occlude`), after the subsample.
    """

    photometric: float = 0.0
    rotate_deg: float = 0.0     # in-plane rotation of the query camera, U(-r, r) degrees (.inputs.view_jitter)
    zoom: float = 0.0           # query zoom U(1, 1 + z), a centred crop (.inputs.view_jitter)
    occlusion: float = 0.0      # occlude the cloud as the benchmark's sweep does, ratio U(0, o) (i2pbench.loader.occlude)


class TeacherTask:
    """2D3D-MATR training on a prepared folder.

    Params (``--param k=v``): any MATRConfig field (e.g. ``max_points_train=6000``), any
    LossConfig field (e.g. ``coarse_negative_rule=fixed``) and any SampleConfig field (e.g.
    ``photometric=1``); ``init`` (``--init``) starts a fresh run from a checkpoint's weights and
    neighbour limits; ``mix`` (``--mix FOLDER[:WEIGHT]``, a list) adds prepared folders whose
    train pairs are drawn together with ``data``'s (weight 1), see
    :class:`i2pbench.loader.MixedTrainPairs`; validation stays on ``data``.
    """

    name = "teacher"
    # what a task built on this one (the dense-descriptor baselines) replaces
    preset_config = staticmethod(preset)
    loss_config_cls = LossConfig
    model_cls = MATR
    matcher_cls = TeacherMatcher
    checkpoint_format = CHECKPOINT_FORMAT

    def __init__(self, data: str | Path, preset_name: str = "cpu", params: dict | None = None):
        self.data = Path(data)
        self.preset_name = preset_name
        params = dict(params or {})
        self.init = params.pop("init", None)   # start from this checkpoint's weights (fresh runs)
        # more prepared folders whose train pairs are drawn with this one's ("FOLDER[:WEIGHT]"; its weight is 1)
        mix = params.pop("mix", None) or []
        self.mix = [parse_mix(spec) for spec in ([mix] if isinstance(mix, str) else mix)]
        cfg = self.preset_config(preset_name)
        loss = self.loss_config_cls()
        sample_cfg = SampleConfig()
        mfields, lfields, sfields = set(asdict(cfg)), set(asdict(loss)), set(asdict(sample_cfg))
        for name in params:
            if name not in mfields | lfields | sfields:
                raise unknown_name_error(name, mfields | lfields | sfields | {"init", "mix"}, f"trainer {self.name!r}")
        pick = lambda names: {k: v for k, v in params.items() if k in names}  # noqa: E731
        self.cfg = cast_fields(cfg, pick(mfields))
        self.loss_cfg = cast_fields(loss, pick(lfields))
        self.sample_cfg = cast_fields(sample_cfg, pick(sfields))
        for name, hi in (("photometric", 4.0), ("rotate_deg", 180.0), ("zoom", 1.0), ("occlusion", 0.9)):
            value = getattr(self.sample_cfg, name)
            if not (0.0 <= value <= hi):
                raise ValueError(f"{name} must be in [0, {hi:g}], got {value}")
        # one source draws exactly its own pairs in order (MixedTrainPairs); refuses an empty one
        sources = [PreparedPairs(folder, "train") for folder in [self.data] + [f for f, _ in self.mix]]
        self.train_pairs = MixedTrainPairs(sources, [1.0] + [w for _, w in self.mix])
        self.input_cfg = self.cfg.input_config()
        self.neighbor_limits: list[int] | None = None

    @staticmethod
    def default_settings(preset_name: str) -> dict:
        # a preset's family is its first word: cpu-xfeat trains with the cpu settings
        return dict(SETTINGS.get(preset_name.split("-")[0], SETTINGS["paper"]))

    def config(self) -> dict:
        first = self.train_pairs.sources[0]
        cfg = {"preset": self.preset_name, "model": self.cfg.to_dict(), "loss": asdict(self.loss_cfg),
               "data": str(self.data.resolve()), "train_pairs": len(first),
               "protocol": first.protocol.name, "init": self.init}
        if self.mix:  # only when set: runs from before the option still resume
            cfg["mix"] = [{"data": str(src.folder.resolve()), "weight": w, "train_pairs": len(src),
                           "protocol": src.protocol.name}
                          for src, w in zip(self.train_pairs.sources[1:], self.train_pairs.weights[1:])]
        if self.sample_cfg != SampleConfig():  # only when set: runs from before the option still resume
            # photometric (the first option) always, the later ones when set: older runs compare equal
            default = asdict(SampleConfig())
            cfg["sample"] = {k: v for k, v in asdict(self.sample_cfg).items() if k == "photometric" or v != default[k]}
        return cfg

    def _init_checkpoint(self):
        """The ``init`` weights and checkpoint dict, read once (prepare_state and initialize both need them)."""
        if getattr(self, "_init_loaded", None) is None:
            teacher, ckpt = self.load_init()
            if teacher.cfg != self.cfg:
                raise ValueError(f"{self.init}: its configuration differs from preset {self.preset_name!r} "
                                 "with these params")
            self._init_loaded = (teacher, ckpt)
        return self._init_loaded

    def load_init(self):
        """(model, checkpoint dict) of the ``init`` checkpoint."""
        return load_checkpoint(self.init, self.preset_name)

    def matcher_from_model(self, model):
        """The inference plug-in around an in-memory model (validation)."""
        return self.matcher_cls.from_model(model, self.neighbor_limits)

    def initialize(self, model) -> None:
        """Called once for a fresh run (not on resume): a pretrained image branch's weights, then
        the ``init`` weights (which replace them)."""
        load_pretrained_weights(model)
        if self.init:
            target = getattr(model, "teacher", model)
            target.load_state_dict(self._init_checkpoint()[0].state_dict(), strict=True)

    def prepare_state(self) -> dict:
        if self.init:  # keep the calibrated limits the weights were trained with
            limits = self._init_checkpoint()[1].get("neighbor_limits")
            if limits:
                return {"neighbor_limits": [int(v) for v in limits]}
        def clouds():
            for src in self.train_pairs.sources:
                for row in src.rows:
                    yield random_subset(src.points(row), self.cfg.max_points_train,
                                        stable_seed("calibrate", row["pair_id"]))
        limits = calibrate_neighbor_limits(clouds(), self.cfg.num_stages, self.cfg.base_voxel_m, self.cfg.base_radius_m)
        return {"neighbor_limits": limits}

    def load_state(self, state: dict) -> None:
        self.neighbor_limits = [int(v) for v in state["neighbor_limits"]]

    def build_model(self) -> MATR:
        return self.model_cls(self.cfg)

    def train_size(self) -> int:
        return len(self.train_pairs)

    def sample(self, index: int, seed: int) -> dict:
        rng = np.random.default_rng(seed)
        pair, target = self.train_pairs.load(index)
        pts = random_subset(pair.points, self.cfg.max_points_train, rng)
        sc = self.sample_cfg
        image = photometric_jitter(pair.image, rng, sc.photometric)  # no draw when 0 (as below)
        image, depth, intr, cam_from_cloud = view_jitter(image, target.depth, pair.intrinsics, target.cam_from_cloud,
                                                         rng, sc.rotate_deg, sc.zoom)
        if sc.occlusion > 0:
            pts = occlude(pts, rng.uniform(0.0, sc.occlusion), int(rng.integers(2**31)))
        inp = build_input(image, pts, intr, self.input_cfg, self.neighbor_limits, depth=depth,
                          cam_from_cloud=cam_from_cloud, rng=rng)
        if len(inp.gt["pcd_corr"]) == 0:
            raise ValueError(f"{pair.pair_id}: no ground-truth pixel-point pairs")
        batch = inp.to_torch()
        batch["scale"] = inp.scale
        return batch

    def forward_inputs(self, batch: dict, device) -> tuple:
        if str(device) != "cpu":
            for k in ("image", "feats", "img_node_mask", "pcd_node_mask", "pcd_knn_indices", "pcd_knn_mask"):
                batch[k] = batch[k].to(device)
            for k in ("points", "neighbors", "subsampling", "upsampling"):
                batch[k] = [t.to(device) for t in batch[k]]
            batch["gt"] = {k: v.to(device) for k, v in batch["gt"].items()}
        return batch["image"], batch["feats"], batch["points"], batch["neighbors"], batch["subsampling"], batch["upsampling"]

    def loss(self, feats: dict, batch: dict, generator) -> dict:
        return teacher_loss(feats, batch, self.loss_cfg, generator)

    def validate(self, model: MATR, pairs: int) -> dict:
        from i2pbench.evaluate import eval_settings, evaluate_pair

        split = "val"
        val = PreparedPairs(self.data, "val", depth_to_matcher=True)
        if len(val) == 0:  # e.g. 7scenes-mini has no val sequence: watch the fit on train pairs
            split, val = "train", PreparedPairs(self.data, "train", depth_to_matcher=True)
        idx = np.unique(np.linspace(0, len(val) - 1, min(pairs, len(val))).round().astype(int))
        matcher = self.matcher_from_model(model)
        s = eval_settings(val.protocol, "opencv", 1)
        rows = []
        for i in idx:
            pair, target = val.load(int(i))
            rows.append(evaluate_pair(matcher.match(pair), pair, target, s, val.protocol))
        mean = {k: float(np.nanmean([r[k] for r in rows])) for k in ("ir", "fmr", "rr", "pir", "n_corr")}
        return {"split": split, "pairs": len(rows)} | mean

    def export(self, model: MATR) -> dict:
        return {"format": self.checkpoint_format, "preset": self.preset_name, "config": self.cfg.to_dict(),
                "neighbor_limits": self.neighbor_limits, "model": model.state_dict(),
                "loss": asdict(self.loss_cfg), "data": str(self.data)}
