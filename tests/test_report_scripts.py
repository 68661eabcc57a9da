"""The analysis scripts under scripts/ that the reports quote: their arithmetic on hand-built rows."""

import importlib.util
import math
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    """Import scripts/NAME.py as its command line does: with scripts/ on the path (they share helpers)."""
    if str(ROOT / "scripts") not in sys.path:
        sys.path.insert(0, str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_failure_modes_bucket_each_pair_once_by_its_pose_error():
    mod = _load("rr_failure_modes")
    res = pd.DataFrame({
        "pair_id": ["a", "b", "c", "d", "e"],
        "rr": [1.0, 0.0, 0.0, 0.0, 0.0],
        "rmse_m": [0.04, 0.15, 0.199, 0.8, math.nan],   # threshold 0.1: c is still a near miss
        "ir": [0.5, 0.3, 0.2, 0.1, 0.0],
        "n_corr": [300, 280, 250, 200, 3],
    })
    got = {name.split(" (")[0]: list(g["pair_id"]) for name, g in mod.buckets(res, 0.1)}
    assert got == {"registered": ["a"], "near miss": ["b", "c"], "far off": ["d"], "no pose": ["e"]}


def test_pnp_inlier_check_registers_exact_matches_and_not_too_few_or_wrong_ones():
    from types import SimpleNamespace

    import numpy as np

    from i2pbench.types import Intrinsics

    mod = _load("pnp_inlier_check")
    intr = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
    rng = np.random.default_rng(0)
    cloud = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-0.8, 0.8, 200), rng.uniform(2, 4, 200)])
    cam_from_cloud = np.eye(4)
    cam_from_cloud[:3, 3] = [0.05, -0.02, 0.1]
    cam = cloud + cam_from_cloud[:3, 3]
    pixels = np.column_stack([500 * cam[:, 0] / cam[:, 2] + 320, 500 * cam[:, 1] / cam[:, 2] + 240])
    pair = SimpleNamespace(intrinsics=intr, points=cloud)
    target = SimpleNamespace(cam_from_cloud=cam_from_cloud, depth=np.zeros((480, 640)))   # depth: IR only
    s = {"solver": "opencv", "pnp_reprojection_px": 8.0, "pnp_max_iterations": 50000, "pnp_confidence": 0.99,
         "rmse_threshold_m": 0.1, "inlier_threshold_m": 0.05, "fmr_threshold": 0.1, "ransac_seeds": 1}
    assert mod.registered(pixels, cloud, pair, target, s)
    assert not mod.registered(pixels[:3], cloud[:3], pair, target, s)         # fewer than 4: not registered
    wrong = pixels[rng.permutation(len(pixels))]                               # every match an outlier
    assert not mod.registered(wrong, cloud, pair, target, s)
    # consensus: the true pose explains every exact match; a pose 10 cm off along x explains fewer
    assert mod.consensus(pixels, cloud, intr, cam_from_cloud, 8.0) == len(cloud)
    shifted = cam_from_cloud.copy()
    shifted[0, 3] += 0.1
    assert mod.consensus(pixels, cloud, intr, shifted, 8.0) < len(cloud)
    behind = cam_from_cloud.copy()
    behind[2, 3] -= 10.0                                                       # every point behind the camera
    assert mod.consensus(pixels, cloud, intr, behind, 1e9) == 0


def test_teamatch_seeds_reports_the_seeds_named_and_refuses_ones_never_run():
    """scripts/teamatch_seeds.sh as a dry run (I=echo): REPORT_SEEDS sets the seeds the report covers,
    and a seed that is only reported must already have both evaluations (else exit 2, naming it)."""
    import os
    import subprocess

    env = dict(os.environ, I="echo", THREADS="1", STEPS="987654", SEEDS="2")   # a run folder that does not exist

    def run(**extra):
        return subprocess.run(["bash", str(ROOT / "scripts" / "teamatch_seeds.sh")], env=dict(env, **extra),
                              capture_output=True, text=True)

    ok = run()
    assert ok.returncode == 0, ok.stderr
    report = [line for line in ok.stdout.splitlines() if line.startswith("report ")]
    assert len(report) == 1 and "eval-teacher-s2:teacher +FT" in report[0] and "-s1:" not in report[0]

    refused = run(REPORT_SEEDS="1 2")
    assert refused.returncode == 2
    assert "runs/teamatch-seeds-987654/eval-teacher-s1 does not exist" in refused.stderr
    assert refused.stdout == ""   # refused before anything is trained


def test_teamatch_seeds_from_scratch_trains_both_arms_without_an_init():
    """INIT=scratch: neither arm gets --init (both start from the seeded initial weights), and the
    report's labels drop "+FT"; any other INIT is passed to both arms."""
    import os
    import subprocess

    env = dict(os.environ, I="echo", THREADS="1", STEPS="987654", SEEDS="1")

    def lines(**extra):
        out = subprocess.run(["bash", str(ROOT / "scripts" / "teamatch_seeds.sh")], env=dict(env, **extra),
                             capture_output=True, text=True, check=True).stdout.splitlines()
        return [l for l in out if l.startswith("train ")], [l for l in out if l.startswith("report ")][0]

    trains, report = lines(INIT="scratch", TAG="scratch")
    assert len(trains) == 2 and all("--init" not in t for t in trains)
    assert "teamatch-seeds-987654-scratch/eval-teamatch-s1:TeaMatch " in report + " " and "+FT" not in report
    assert report.endswith("--delta-against teacher --out reports/teamatch_cpu/7scenes-mini-seeds-987654-scratch")
    trains, report = lines(INIT="checkpoints/some.pt")
    assert all("--init checkpoints/some.pt" in t for t in trains) and "--delta-against teacher +FT" in report


def test_teamatch_seeds_passes_tm_params_to_the_teamatch_arms_only():
    """TM_PARAMS="k=v ...": every TeaMatch training command gets --param k=v, the teacher's none
    (the teacher task has no TeaMatch settings)."""
    import os
    import subprocess

    env = dict(os.environ, I="echo", THREADS="1", STEPS="987654", SEEDS="1", INIT="scratch",
               TM_PARAMS="pose_min_inlier_ratio=0 lambda_t=0.2")
    out = subprocess.run(["bash", str(ROOT / "scripts" / "teamatch_seeds.sh")], env=env,
                         capture_output=True, text=True, check=True).stdout.splitlines()
    trains = [l for l in out if l.startswith("train ")]
    assert [t.split()[1] for t in trains] == ["teacher", "teamatch"]
    assert "--param pose_min_inlier_ratio=0 --param lambda_t=0.2" in trains[1]
    assert "pose_min_inlier_ratio" not in trains[0]


def test_teamatch_seeds_parallel_arms_runs_each_arm_seed_after_seed_and_stops_on_a_failure(tmp_path):
    """PARALLEL=arms: two chains side by side, each one arm's seeds in order (train, then evaluate,
    per seed), and the report only after both. Unlike PARALLEL=1 the fast arm does not wait for the
    slow one at each seed: with a fake i2pbench whose TeaMatch training is slow, the teacher's seed-2
    training starts before TeaMatch's seed 1 ends. A failed run fails the script before the report;
    an unknown PARALLEL value is refused before anything runs."""
    import os
    import subprocess

    log = tmp_path / "log"
    fake = tmp_path / "fake_i2pbench"   # records "start|end COMMAND OUT-FOLDER", TeaMatch training slow
    fake.write_text('#!/usr/bin/env bash\nout=$(echo "$@" | sed "s/.*--out \\([^ ]*\\).*/\\1/")\n'
                    'echo "start $1 ${out##*/}" >> "$LOG"\n'
                    'case "$1 $2" in "train teamatch") sleep 1.5 ;; *) sleep 0.1 ;; esac\n'
                    'echo "end $1 ${out##*/}" >> "$LOG"\n')
    fake.chmod(0o755)
    env = dict(os.environ, I=str(fake), LOG=str(log), THREADS="1", STEPS="987654", SEEDS="1 2", INIT="scratch")

    def run(**extra):
        log.write_text("")
        done = subprocess.run(["bash", str(ROOT / "scripts" / "teamatch_seeds.sh")], env=dict(env, **extra),
                              capture_output=True, text=True)
        return done, log.read_text().splitlines()

    ok, events = run(PARALLEL="arms")
    assert ok.returncode == 0, ok.stderr
    for arm in ("teacher", "teamatch"):
        mine = [e.split(None, 1)[1] for e in events if e.startswith("start ") and arm + "-s" in e]
        assert mine == [f"train {arm}-s1", f"eval eval-{arm}-s1", f"train {arm}-s2", f"eval eval-{arm}-s2"]
    assert events.index("start train teacher-s2") < events.index("end train teamatch-s1")
    assert events[-4:] == ["start report 7scenes-mini-seeds-987654", "end report 7scenes-mini-seeds-987654",
                           "start plot-training curves.png", "end plot-training curves.png"]   # after both chains
    lockstep, events = run(PARALLEL="1")   # the per-seed mode waits for both arms
    assert lockstep.returncode == 0 and events.index("start train teacher-s2") > events.index("end train teamatch-s1")

    failed, events = run(PARALLEL="arms", I="false")
    assert failed.returncode != 0 and not any("report" in e for e in events)
    refused, events = run(PARALLEL="2")
    assert refused.returncode == 2 and "PARALLEL=2" in refused.stderr and events == []
    assert run(PARALLEL="arms", THREADS="2")[0].returncode == 2   # two 2-thread chains would share 2 cores


def test_teamatch_seeds_ablation_rows_runs_only_the_rows_named_and_refuses_a_typo():
    """ABLATIONS=1 ABLATION_ROWS="...": only the rows named are trained (first seed, --ablation ROW),
    evaluated and reported, in that order; without ABLATION_ROWS every row runs; an unknown row is
    refused (exit 2, naming it) before anything is trained."""
    import os
    import subprocess

    env = dict(os.environ, I="echo", THREADS="1", STEPS="987654", SEEDS="3 4", ABLATIONS="1", INIT="scratch")

    def run(**extra):
        return subprocess.run(["bash", str(ROOT / "scripts" / "teamatch_seeds.sh")], env=dict(env, **extra),
                              capture_output=True, text=True)

    ok = run(ABLATION_ROWS="reading=literal losses=corr")
    assert ok.returncode == 0, ok.stderr
    rows = [l for l in ok.stdout.splitlines() if l.startswith("train teamatch") and "--ablation" in l]
    assert [r.split("--ablation ")[1] for r in rows] == ["reading=literal", "losses=corr"]
    assert "/teamatch-reading-literal-s3 " in rows[0] and all("--seed 3" in r for r in rows)
    report = [l for l in ok.stdout.splitlines() if l.startswith("report ") and "/ablations" in l]
    assert len(report) == 1 and "eval-teamatch-reading-literal-s3:TeaMatch reading=literal" in report[0]
    assert "eval-teamatch-losses-corr-s3:TeaMatch losses=corr" in report[0] and "split=none" not in report[0]

    every = run()
    assert every.returncode == 0, every.stderr
    assert sum("--ablation" in l for l in every.stdout.splitlines() if l.startswith("train ")) == 11

    typo = run(ABLATION_ROWS="reading=literal loss=corr")
    assert typo.returncode == 2 and "unknown row loss=corr" in typo.stderr
    assert typo.stdout == ""
