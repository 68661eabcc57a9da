"""scripts/in_progress.sh: an unfinished training's resume state goes into checkpoints/in-progress/
and comes back into runs/, never over a run folder that is further along."""

import shutil
import subprocess

from conftest import REPO


def _run(root, *args):
    return subprocess.run(["bash", str(root / "scripts" / "in_progress.sh"), *args], cwd=root, capture_output=True,
                          text=True, timeout=60)


def _fake_run(folder, steps: int, payload: bytes = b"state"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "checkpoint.pt").write_bytes(payload)
    (folder / "run.json").write_text('{"task": "teacher"}\n')
    rows = "".join(f"{s},0,0.0001\n" for s in range(1, steps + 1))
    (folder / "train_log.csv").write_text("step,epoch,lr\n" + rows)


def test_save_restore_and_keep_the_further_run(tmp_path):
    (tmp_path / "scripts").mkdir()
    shutil.copy(REPO / "scripts" / "in_progress.sh", tmp_path / "scripts")
    run = tmp_path / "runs" / "exp" / "arm-s1"
    _fake_run(run, 120, b"at-120")
    res = _run(tmp_path, "save", "runs/exp/arm-s1")
    assert res.returncode == 0 and "log at step 120" in res.stdout, res.stdout + res.stderr
    saved = tmp_path / "checkpoints" / "in-progress" / "exp" / "arm-s1"
    assert (saved / "checkpoint.pt").read_bytes() == b"at-120" and (saved / "run.json").is_file()
    assert "arm-s1: step 120" in _run(tmp_path, "list").stdout

    shutil.rmtree(tmp_path / "runs")                       # a new machine: no runs/
    res = _run(tmp_path, "restore")
    assert res.returncode == 0 and "restored runs/exp/arm-s1 at step 120" in res.stdout
    assert (run / "checkpoint.pt").read_bytes() == b"at-120"

    _fake_run(run, 180, b"at-180")                         # the run went on here: restore keeps it
    res = _run(tmp_path, "restore")
    assert "kept runs/exp/arm-s1" in res.stdout and (run / "checkpoint.pt").read_bytes() == b"at-180"

    (run / "checkpoint.pt").unlink()                       # a run that has not checkpointed yet
    res = _run(tmp_path, "save", "runs/exp/arm-s1")
    assert res.returncode == 1 and "checkpoint.pt: missing" in res.stderr
    assert (saved / "checkpoint.pt").read_bytes() == b"at-120"    # the saved copy is untouched
    res = _run(tmp_path, "save", "data/x")
    assert res.returncode == 2 and "not a runs/EXPERIMENT/ARM folder" in res.stderr
