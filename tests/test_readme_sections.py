"""The documented "your own data" sections (README and docs/) run as written (on data these tests make)."""

import contextlib
import json
import re
import shlex
import subprocess
import sys

import numpy as np
import pytest
from conftest import REDKITCHEN, REPO, cli, need

PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def section(title: str) -> str:
    """The text of the section ``## title`` in the README or a docs/ page (up to the next ``## ``)."""
    for page in PAGES:
        m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", page.read_text(), re.S | re.M)
        if m:
            return m.group(1)
    raise AssertionError(f"no page has a section {title!r}")


def blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, re.S)


def commands(text: str) -> list[str]:
    """The shell commands of a section's bash blocks (continuation lines joined)."""
    out = []
    for block in blocks(text, "bash"):
        for cmd in block.replace("\\\n", " ").splitlines():
            cmd = cmd.split("  #")[0].strip()
            if cmd:
                out.append(cmd)
    return out


def run_as_written(cmd: str, cwd) -> subprocess.CompletedProcess:
    """One README command in ``cwd``: an ``i2pbench`` command runs in this process (the same
    command line, parsed by the same app, without a new process's torch import)."""
    args = shlex.split(cmd)
    if args[0] == ".venv/bin/i2pbench":
        with contextlib.chdir(cwd):
            res = cli(*args[1:])
    else:
        res = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, f"{cmd}\n{res.stdout}\n{res.stderr}"
    return res


def test_register_your_own_image_and_cloud(real_mini, tmp_path):
    import open3d as o3d

    from i2pbench.files import format_matrix

    out = real_mini.out
    row = next(r for r in real_mini.pairs if r["pair_id"] == "redkitchen-seq-01-i000400-c000425")
    (tmp_path / "my_image.jpg").write_bytes((out / row["image_file"]).read_bytes())
    (tmp_path / "my_depth.png").write_bytes((out / row["depth_file"]).read_bytes())
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.load(out / row["cloud_file"]).astype(np.float64)))
    o3d.io.write_point_cloud(str(tmp_path / "my_cloud.ply"), pcd)
    (tmp_path / "my_intrinsics.txt").write_text(format_matrix(np.asarray(row["intrinsics"])))
    (tmp_path / "my_gt_pose.txt").write_text(format_matrix(np.asarray(row["cloud_to_image"])))
    (tmp_path / "checkpoints").symlink_to(REPO / "checkpoints")
    cmds = commands(section("Register your own image and cloud"))
    assert len(cmds) == 2
    for cmd in cmds:
        run_as_written(cmd, tmp_path)
    mine = json.loads((tmp_path / "runs/register-mine/pose.json").read_text())
    assert mine["matcher"]["name"] == "teacher" and mine["num_correspondences"] > 0
    assert len(mine["matcher"]["checkpoint_sha256"]) == 64
    assert (mine["cam_from_cloud"] is None) == (not mine["found"])
    oracle = json.loads((tmp_path / "runs/register-oracle/pose.json").read_text())
    vs = oracle["against_ground_truth"]
    assert oracle["found"] and vs["rre_deg"] < 1.0 and vs["rte_m"] < 0.02
    for run in ("register-mine", "register-oracle"):
        for pic in ("correspondences.png", "projection.png"):
            assert (tmp_path / "runs" / run / pic).read_bytes()[:4] == b"\x89PNG"


def test_register_refuses_what_users_get_wrong(real_mini, tmp_path):
    from i2pbench.register import RegisterError, register

    out = real_mini.out
    row = next(r for r in real_mini.pairs if r["split"] == "test")
    img, dep = out / row["image_file"], out / row["depth_file"]
    cloud_mm = tmp_path / "mm.npy"
    np.save(cloud_mm, np.load(out / row["cloud_file"]) * 1000.0)
    with pytest.raises(RegisterError, match="millimetres"):
        register(img, cloud_mm, "585,585,320,240", "random", tmp_path / "a")
    cloud = out / row["cloud_file"]
    with pytest.raises(RegisterError, match="does not fit the 640x480 image"):
        register(img, cloud, "1170,1170,640,480", "random", tmp_path / "b")
    with pytest.raises(RegisterError, match="reads the query depth"):
        register(img, cloud, "585,585,320,240", "teacher", tmp_path / "c",
                 checkpoint=REPO / "checkpoints" / "teacher-cpu-7scenes-mini.pt")   # a zoo file
    with pytest.raises(RegisterError, match="is an oracle"):
        register(img, cloud, "585,585,320,240", "oracle", tmp_path / "d", depth_path=dep)
    few = register(img, cloud, "585,585,320,240", "random", tmp_path / "e", params={"count": 3})
    assert few["found"] is False and few["cam_from_cloud"] is None and "fewer than 4" in few["reason"]
    assert json.loads((tmp_path / "e" / "pose.json").read_text())["cam_from_cloud"] is None


def test_build_a_benchmark_from_your_own_scans(tmp_path):
    import shutil

    src = need(REDKITCHEN) / "redkitchen" / "seq-01"
    for k, seq in enumerate(("monday", "tuesday", "wednesday", "thursday")):
        dst = tmp_path / "my_scans" / "home" / seq
        dst.mkdir(parents=True)
        for i in range(50):
            for suffix in ("color.jpg", "depth.png", "pose.txt"):
                shutil.copyfile(src / f"frame-{50 * k + i:06d}.{suffix}", dst / f"frame-{i:06d}.{suffix}")
    (tmp_path / "protocols").symlink_to(REPO / "protocols")
    cmds = commands(section("Build a benchmark from your own RGB-D scans"))
    assert len(cmds) == 3
    for cmd in cmds:
        if cmd.startswith("cp "):
            subprocess.run(shlex.split(cmd), cwd=tmp_path, check=True)
        else:
            run_as_written(cmd, tmp_path)
    summary = json.loads((tmp_path / "data/my-scans/summary.json").read_text())
    assert summary["pairs"]["test"] > 0 and summary["pairs"]["train"] > 0
    evals = list((tmp_path / "runs/my-scans-oracle/occlusion-0.00").glob("eval-*/summary.json"))
    assert evals and json.loads(evals[0].read_text())["mean_over_pairs"]["rr"] == 1.0


def test_add_your_own_matcher_passes_the_conformance_checks(tmp_path):
    from test_matchers_conformance import check_matcher

    code = blocks(section("Add your own matcher"), "python")
    assert len(code) == 1
    namespace: dict = {}
    exec(compile(code[0], "README.md", "exec"), namespace)
    check_matcher(namespace["RandomPixels"], {}, tmp_path)


def test_protocol_cards(tmp_path):
    """The section's commands run as written; --check fails (exit 2) on a typo, naming the key."""
    for cmd in commands(section("Protocol cards")):
        run_as_written(cmd, REPO)
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "protocols" / "rgbd.toml").read_text().replace("max_depth_m", "max_depht_m"))
    res = subprocess.run([sys.executable, "-m", "i2pbench.cli", "protocols", "--check", str(bad)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "did you mean 'max_depth_m'" in res.stdout
