"""TeaMatch settings (docs/teamatch.md defaults) and the named ablations of the paper's Tables 4-6."""

from __future__ import annotations

from dataclasses import dataclass

MODES = ("image", "geometry", "context", "lowrank")


@dataclass(frozen=True)
class TeaMatchConfig:
    lambda_t: float = 0.1               # L = L_task + lambda_t * mean over modes of the teach losses
    losses: str = "corr+inlier+pose"    # any of corr, inlier, pose joined by '+', or 'none'
    split: str = "patch"                # patch (disjoint coarse pairs), random (matches), none (teach = meta)
    modes: str = "all"                  # all, none (no degradation), or modes joined by '+'
    beta_corr: float = 1.0
    beta_inlier: float = 1.0
    beta_pose: float = 1.0
    teach_ratio: float = 0.5            # rho
    fine_topk: int = 2                  # fine candidates per pixel inside each coarse pair
    logit_temperature: float = 0.1      # s_j = cosine / temperature
    target_temperature: float = 1.0     # y_j = sigmoid(s_j / tau)
    detach_targets: bool = True
    max_candidates: int = 4096
    add_gt_pairs: bool = False          # also the ground-truth patch pairs (literal reading: True)
    d: int = 256                        # phi output width
    d_h: int = 16                       # probe width
    d_b: int = 16                       # low-rank bottleneck
    image_drop: float = 0.5
    geometry_noise: float = 0.5         # x the f_P block's std
    geometry_xyz_noise_m: float = 0.01
    ridge_lambda: float = 1e-2
    inlier_residual: str = "reprojection"   # or '3d' (back-projected pixel, only where depth exists)
    inlier_delta_px: float = 8.0        # full-resolution pixels
    inlier_delta_m: float = 0.05
    pose_grad: str = "full"             # full (differentiable PnP) or proxy (detached solve)
    pose_steps: int = 10
    pose_max_candidates: int = 512      # meta candidates fed to the weighted PnP (subset; ours)
    # the corrected readings (docs/teamatch.md, "Readings where the paper is open"); `--ablation reading=literal` restores the
    # first implementation's literal readings as one ablation row
    logit_center: float = 0.5           # s_j = (cos - center) / T: 0 at the teacher's fine threshold (literal: 0)
    probe_output: str = "clamp"         # p_j = clamp(P_meta, 0, 1) | sigmoid (literal) | logit (probes fit s_j / tau)
    candidate_cap: str = "per-pair"     # per-pair: subsample pixels in every coarse pair | whole-pairs (literal)
    pose_start: str = "ransac"          # Gauss-Newton from a detached PnP-RANSAC pose | dlt (literal)
    pose_loss: str = "smooth"           # e / (1 + e) | clip (literal: clamp at 0.5 rad + 0.5 m)
    pose_subset: str = "pair"           # candidates drawn across coarse pairs | random (literal)
    # L_pose only where the pose subset can give a pose: at least this share of it are correct
    # correspondences (ground-truth residual under the inlier threshold), else the sample's L_pose is
    # logged but gives no gradient (ours; 0 = no gate). An untrained teacher's subset holds ~no correct
    # candidates, RANSAC returns chance consensus starts 3-46 m off, and the Gauss-Newton solve is so
    # ill-conditioned that L_pose's gradient on the teacher reaches 1.6e3 against the matching loss's
    # ~45: training from scratch stalls (docs/teamatch.md, the loss). A registering teacher's subsets
    # hold 31-42 % (the 3,654-step mini teacher), so they pass. Applies to pose_grad = full with the
    # RANSAC start (the proxy and the DLT start are never gated).
    pose_min_inlier_ratio: float = 0.1

    def loss_set(self) -> set[str]:
        if self.losses == "none":
            return set()
        out = set(self.losses.split("+"))
        bad = out - {"corr", "inlier", "pose"}
        if bad:
            raise ValueError(f"unknown TeaMatch losses {sorted(bad)} (corr, inlier, pose)")
        return out

    def mode_list(self) -> list[str]:
        if self.modes == "all":
            return list(MODES)
        if self.modes == "none":
            return ["none"]
        out = self.modes.split("+")
        bad = set(out) - set(MODES)
        if bad:
            raise ValueError(f"unknown degradation modes {sorted(bad)} ({', '.join(MODES)}, all, none)")
        return out

    def validate(self) -> "TeaMatchConfig":
        self.loss_set()
        self.mode_list()
        if self.split not in ("patch", "random", "none"):
            raise ValueError(f"split must be patch, random or none, not {self.split!r}")
        if self.pose_grad not in ("full", "proxy"):
            raise ValueError(f"pose_grad must be full or proxy, not {self.pose_grad!r}")
        if self.inlier_residual not in ("reprojection", "3d"):
            raise ValueError(f"inlier_residual must be reprojection or 3d, not {self.inlier_residual!r}")
        if not 0.0 <= self.pose_min_inlier_ratio <= 1.0:
            raise ValueError(f"pose_min_inlier_ratio must lie in [0, 1], not {self.pose_min_inlier_ratio!r}")
        for name, allowed in (("probe_output", ("clamp", "sigmoid", "logit")),
                              ("candidate_cap", ("per-pair", "whole-pairs")), ("pose_start", ("ransac", "dlt")),
                              ("pose_loss", ("smooth", "clip")), ("pose_subset", ("pair", "random"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, not {getattr(self, name)!r}")
        return self


# every row of the paper's Tables 4, 5 and 6 as a one-word ablation (`--ablation NAME`)
ABLATIONS = {
    # Table 4: teachability losses
    "losses=none": {"losses": "none"},                       # (a) baseline: the plain teacher objective
    "losses=corr": {"losses": "corr"},                       # (b)
    "losses=corr+inlier": {"losses": "corr+inlier"},         # (c)
    "losses=corr+pose": {"losses": "corr+pose"},             # (d)
    "losses=corr+inlier+pose": {},                           # (e) full model (default)
    # Table 5: teach / meta split
    "split=none": {"split": "none"},
    "split=random": {"split": "random"},
    "split=patch": {},
    # Table 6: degradation modes
    "modes=none": {"modes": "none"},
    "modes=image": {"modes": "image"},
    "modes=geometry": {"modes": "geometry"},
    "modes=context": {"modes": "context"},
    "modes=lowrank": {"modes": "lowrank"},
    "modes=all": {},
    # the spec's first readings taken literally (before the 2026-12-15 corrections)
    "reading=literal": {"logit_center": 0.0, "probe_output": "sigmoid", "add_gt_pairs": True,
                        "candidate_cap": "whole-pairs", "pose_start": "dlt", "pose_loss": "clip",
                        "pose_subset": "random", "pose_min_inlier_ratio": 0.0},
}
