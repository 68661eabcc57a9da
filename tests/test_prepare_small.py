"""prepare on tiny datasets built from the format fixture: bad frames, resume, determinism, layouts."""

import pickle

import numpy as np
import pytest
from conftest import card_with
from helpers import fixture_sequence

from i2pbench.manifest import read_pairs
from i2pbench.prepare import PrepareError, prepare


def _corrupt_dataset(root, fixture):
    seq = root / "redkitchen" / "seq-01"
    fixture_sequence(fixture, seq, range(12))
    f = lambda i, s: seq / f"frame-{i:06d}.{s}"  # noqa: E731
    data = f(2, "color.png").read_bytes()
    f(2, "color.png").write_bytes(data[: len(data) // 2])            # truncated PNG colour
    data = f(3, "depth.png").read_bytes()
    f(3, "depth.png").write_bytes(data[: len(data) // 3])            # truncated depth
    f(4, "pose.txt").unlink()                                        # missing pose
    f(5, "pose.txt").write_text("nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")  # NaN pose
    f(6, "pose.txt").write_text("1 0.5 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")  # not rigid
    import cv2

    cv2.imwrite(str(f(7, "depth.png")), np.full((480, 640), 65535, np.uint16))  # all invalid
    return seq


def test_bad_frames_are_skipped_and_counted(tmp_path, format_fixture):
    seq = _corrupt_dataset(tmp_path / "raw", format_fixture)
    res = prepare(tmp_path / "raw", tmp_path / "out", card_with("7scenes", fragment_frames=2), workers=1,
                  show_progress=False)
    fr = res.summary["frames"]
    assert fr["found"] == 12 and fr["valid"] == 6 and fr["skipped"] == 6
    assert fr["skipped_by_reason"] == {"bad_pose": 2, "empty_depth": 1, "missing_pose": 1,
                                       "unreadable_color": 1, "unreadable_depth": 1}
    by_index = {s["index"]: s for s in res.summary["skipped_frames"]}
    assert by_index[2]["file"] == str(seq / "frame-000002.color.png")
    assert by_index[4]["file"].endswith("frame-000004.pose.txt")
    assert "NaN" in by_index[5]["detail"] and "rigid" in by_index[6]["detail"]
    # the 6 valid frames (0, 1, 8, 9, 10, 11) make three 2-frame windows
    assert res.summary["fragments"]["written"] == 3
    assert res.summary["pairs"]["train"] > 0
    for r in read_pairs(tmp_path / "out"):
        pts = np.load(tmp_path / "out" / r["cloud_file"])
        assert pts.dtype == np.float32 and pts.shape[1] == 3 and len(pts) > 1000
        assert (tmp_path / "out" / r["image_file"]).is_file() and (tmp_path / "out" / r["depth_file"]).is_file()
        assert 0.5 <= r["overlap"] <= 1.0


def test_no_usable_frame_is_a_clear_error(tmp_path, format_fixture):
    seq = tmp_path / "raw" / "redkitchen" / "seq-01"
    fixture_sequence(format_fixture, seq, range(2))
    for p in seq.glob("*.pose.txt"):
        p.unlink()
    with pytest.raises(PrepareError, match="missing_pose"):
        prepare(tmp_path / "raw", tmp_path / "out", card_with("7scenes", fragment_frames=2), workers=1,
                show_progress=False)


def test_rerun_is_byte_identical_and_resumes(tmp_path, format_fixture):
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(8))
    card = card_with("7scenes", fragment_frames=2)
    prepare(tmp_path / "raw", tmp_path / "a", card, workers=2, show_progress=False)
    prepare(tmp_path / "raw", tmp_path / "b", card, workers=1, show_progress=False)
    for name in ("pairs.jsonl", "summary.json", "protocol.toml"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    frags = sorted((tmp_path / "a" / "data").rglob("cloud_bin_*.npy"))
    assert len(frags) == 4
    assert [f.read_bytes() for f in frags] == [
        (tmp_path / "b" / f.relative_to(tmp_path / "a")).read_bytes() for f in frags]
    # simulate a run killed after fusing: one fragment gone, manifest and overlap caches gone
    mtimes = {f: f.stat().st_mtime_ns for f in frags}
    frags[1].unlink()
    (tmp_path / "a" / "pairs.jsonl").unlink()
    for c in (tmp_path / "a" / "cache" / "overlaps").iterdir():
        c.unlink()
    before = (tmp_path / "b" / "pairs.jsonl").read_bytes()
    prepare(tmp_path / "raw", tmp_path / "a", card, workers=1, show_progress=False)
    assert (tmp_path / "a" / "pairs.jsonl").read_bytes() == before
    assert frags[1].is_file()
    assert all(f.stat().st_mtime_ns == mtimes[f] for f in frags if f != frags[1])  # not redone


def test_reference_metadata_export(tmp_path, format_fixture):
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-03", range(4))
    res = prepare(tmp_path / "raw", tmp_path / "out", card_with("7scenes", fragment_frames=2), workers=1,
                  export_matr_metadata=True, show_progress=False)
    items = pickle.loads((tmp_path / "out" / "metadata" / "test-full.pkl").read_bytes())
    assert len(items) == res.summary["pairs"]["test"] > 0
    assert pickle.loads((tmp_path / "out" / "metadata" / "train-full.pkl").read_bytes()) == []
    data = tmp_path / "out" / "data"
    for it in items:
        assert set(it) == {"scene_name", "image_file", "depth_file", "cloud_file", "overlap", "cloud_to_image"}
        assert it["cloud_to_image"].shape == (4, 4)
        # the reference parses "<scene>/<seq>/<name>_<number>.<ext>" and reads intrinsics per scene
        for key in ("image_file", "depth_file", "cloud_file"):
            assert (data / it[key]).is_file() and len(it[key].split(".")[0].split("/")) == 3
        assert np.loadtxt(data / it["scene_name"] / "camera-intrinsics.txt").shape == (3, 3)


def _quaternion_wxyz(rot):
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return [w, x, y, z]


def test_rgbdv2_layouts_give_the_same_pairs(tmp_path, format_fixture):
    """The 3DMatch-release and the original UW layout of the same frames prepare to the same pairs."""
    import shutil

    from i2pbench.files import read_pose

    src = format_fixture / "redkitchen" / "seq-01"
    release = tmp_path / "release" / "rgbd-scenes-v2-scene_11" / "seq-01"
    uw_imgs = tmp_path / "uw" / "imgs" / "scene_11"
    uw_imgs.mkdir(parents=True)
    (tmp_path / "uw" / "pc").mkdir()
    lines = []
    for k, idx in enumerate((150, 160, 163, 170)):
        release.mkdir(parents=True, exist_ok=True)
        for suffix in ("color.png", "depth.png", "pose.txt"):
            shutil.copyfile(src / f"frame-{idx:06d}.{suffix}", release / f"frame-{k:06d}.{suffix}")
        shutil.copyfile(src / f"frame-{idx:06d}.color.png", uw_imgs / f"{k:05d}-color.png")
        shutil.copyfile(src / f"frame-{idx:06d}.depth.png", uw_imgs / f"{k:05d}-depth.png")
        pose = read_pose(src / f"frame-{idx:06d}.pose.txt")
        lines.append(" ".join(repr(float(v)) for v in _quaternion_wxyz(pose[:3, :3]) + pose[:3, 3].tolist()))
    (tmp_path / "uw" / "pc" / "11.pose").write_text("\n".join(lines) + "\n")
    (release.parent / "camera-intrinsics.txt").write_text("570.3 0 320\n0 570.3 240\n0 0 1\n")
    card = card_with("rgbdv2", fragment_frames=2)
    a = prepare(tmp_path / "release", tmp_path / "out_a", card, workers=1, show_progress=False).pairs
    b = prepare(tmp_path / "uw", tmp_path / "out_b", card, workers=1, show_progress=False).pairs
    assert len(a) > 0 and [r["pair_id"] for r in a] == [r["pair_id"] for r in b]
    assert all(r["split"] == "test" for r in a)  # scene 11 is a test scene
    for ra, rb in zip(a, b):
        assert abs(ra["overlap"] - rb["overlap"]) < 0.01
        assert np.allclose(ra["cloud_to_image"], rb["cloud_to_image"], atol=2e-3)
        assert np.allclose(ra["intrinsics"], rb["intrinsics"])


def test_train_query_stride_adds_training_queries_only(tmp_path, format_fixture):
    """``train_query_stride = k``: every k-th frame of a train window is a query too, paired by the
    same overlap rule; test windows keep the first frame, so test pairs equal the reference rule's."""
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(8))   # train
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-03", range(8))   # test
    base = prepare(tmp_path / "raw", tmp_path / "base", card_with("7scenes", fragment_frames=4), workers=1,
                   show_progress=False)
    dense = prepare(tmp_path / "raw", tmp_path / "dense", card_with("7scenes", fragment_frames=4, train_query_stride=2),
                    workers=1, show_progress=False)
    by_id = lambda rows: {r["pair_id"]: r for r in rows}  # noqa: E731
    b, d = by_id(base.pairs), by_id(dense.pairs)
    assert {k: v for k, v in b.items()} == {k: d[k] for k in b}          # every reference pair, unchanged
    extra = [r for k, r in d.items() if k not in b]
    assert extra and all(r["split"] == "train" and r["image_frame"] % 4 == 2 for r in extra)
    assert [k for k in d if d[k]["split"] == "test"] == [k for k in b if b[k]["split"] == "test"]
    assert dense.summary["query_images"] == {"train": 4, "val": 0, "test": 2}
    assert base.summary["query_images"] == {"train": 2, "val": 0, "test": 2}
    for r in extra:
        assert (tmp_path / "dense" / r["image_file"]).is_file() and (tmp_path / "dense" / r["depth_file"]).is_file()
        # the pose is that of the query frame, not of its window's first frame
        frame = r["image_frame"]
        first = b[f"redkitchen-seq-01-i{frame - 2:06d}-c{r['cloud_frame']:06d}"]["cloud_to_image"] \
            if f"redkitchen-seq-01-i{frame - 2:06d}-c{r['cloud_frame']:06d}" in b else None
        if first is not None:
            assert not np.allclose(first, r["cloud_to_image"])
    with pytest.raises(ValueError, match="train_query_stride"):
        prepare(tmp_path / "raw", tmp_path / "bad", card_with("7scenes", fragment_frames=4, train_query_stride=-1),
                workers=1, show_progress=False)
    with pytest.raises(ValueError, match="image_frame"):
        prepare(tmp_path / "raw", tmp_path / "bad2", card_with("7scenes", fragment_frames=4, image_frame="middle"),
                workers=1, show_progress=False)


def test_output_folder_is_locked_and_keeps_one_dataset(tmp_path, format_fixture):
    """A second prepare into a folder being written fails at once; a folder prepared from one raw
    root refuses another; a fragment edited on disk is re-fused (content hash), not reused."""
    from i2pbench.prepare import output_lock

    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(8))
    fixture_sequence(format_fixture, tmp_path / "raw2" / "redkitchen" / "seq-01", range(8))
    card = card_with("7scenes", fragment_frames=2)
    with output_lock(tmp_path / "out"):
        with pytest.raises(PrepareError, match="being written by another prepare"):
            prepare(tmp_path / "raw", tmp_path / "out", card, workers=1, show_progress=False)
    first = prepare(tmp_path / "raw", tmp_path / "out", card, workers=1, show_progress=False)
    before = (tmp_path / "out" / "pairs.jsonl").read_bytes()
    with pytest.raises(PrepareError, match="was prepared from"):
        prepare(tmp_path / "raw2", tmp_path / "out", card, workers=1, show_progress=False)
    assert (tmp_path / "out" / "pairs.jsonl").read_bytes() == before          # nothing changed
    frag = tmp_path / "out" / first.pairs[0]["cloud_file"]
    good = frag.read_bytes()
    np.save(frag, np.zeros((10, 3), np.float32))                              # poisoned in place
    again = prepare(tmp_path / "raw", tmp_path / "out", card, workers=1, show_progress=False)
    assert frag.read_bytes() == good and (tmp_path / "out" / "pairs.jsonl").read_bytes() == before
    assert again.summary["pairs"] == first.summary["pairs"]


def test_too_few_frames_warn_and_missing_fragments_are_named(tmp_path, format_fixture):
    from i2pbench.predict import predict

    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(12))
    short = prepare(tmp_path / "raw", tmp_path / "short", card_with("7scenes"), workers=1, show_progress=False)
    assert short.pairs == [] and "needs 25 consecutive valid frames" in short.summary["warnings"][0]
    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-03", range(8))
    res = prepare(tmp_path / "raw", tmp_path / "ok", card_with("7scenes", fragment_frames=2), workers=1,
                  show_progress=False)
    test_pairs = [r for r in res.pairs if r["split"] == "test"]
    (tmp_path / "ok" / test_pairs[0]["cloud_file"]).unlink()
    with pytest.raises(FileNotFoundError, match="missing, e.g. " + test_pairs[0]["cloud_file"]):
        predict(tmp_path / "ok", "random", tmp_path / "run", show_progress=False)
    assert not (tmp_path / "run").exists()


def test_killing_prepare_leaves_no_worker_processes(tmp_path, format_fixture):
    """SIGKILL on prepare's main process takes its spawned workers with it (parent-death signal)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(100))
    code = ("from i2pbench.prepare import prepare\nfrom i2pbench.protocol import load_protocol\n"
            "if __name__ == '__main__':\n"
            f"    prepare({str(tmp_path / 'raw')!r}, {str(tmp_path / 'out')!r}, load_protocol('7scenes'), "
            "workers=2, show_progress=False)\n")
    script = tmp_path / "run_prepare.py"
    script.write_text(code)
    proc = subprocess.Popen([sys.executable, str(script)])

    def children(pid):
        out = []
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d.name))
                except (OSError, IndexError, ValueError):
                    pass
        return out

    kids = []
    for _ in range(300):   # wait until the pool's workers exist
        kids = [k for k in children(proc.pid)]
        if len(kids) >= 2 or proc.poll() is not None:
            break
        time.sleep(0.1)
    assert proc.poll() is None and kids, "prepare finished before its workers could be seen"
    time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    for _ in range(300):
        alive = [k for k in kids if Path(f"/proc/{k}").exists() and "Z" not in (Path(f"/proc/{k}/stat").read_text()
                                                                                .rsplit(")", 1)[1].split()[:1])]
        if not alive:
            break
        time.sleep(0.1)
    info = {k: Path(f"/proc/{k}/cmdline").read_bytes().replace(b"\0", b" ")[:120] for k in alive
            if Path(f"/proc/{k}").exists()}
    assert not alive, f"worker processes outlived prepare: {info}"


def test_overlaps_are_kept_as_they_finish(tmp_path, format_fixture, monkeypatch):
    """A run that dies in the overlap stage keeps the overlaps it had measured (cached one image
    at a time), and the rerun measures only the rest."""
    import i2pbench.prepare as prep

    fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / "seq-01", range(10))
    card = card_with("7scenes", fragment_frames=2)
    real, calls = prep._overlap_task, []

    def dies_on_the_third(job):
        calls.append(job.depth_file)
        if len(calls) == 3:
            raise KeyboardInterrupt("killed")
        return real(job)

    monkeypatch.setattr(prep, "_overlap_task", dies_on_the_third)
    with pytest.raises(KeyboardInterrupt):
        prepare(tmp_path / "raw", tmp_path / "out", card, workers=1, show_progress=False)
    assert len(list((tmp_path / "out" / "cache" / "overlaps").iterdir())) == 2
    calls.clear()
    monkeypatch.setattr(prep, "_overlap_task", lambda job: calls.append(job.depth_file) or real(job))
    res = prepare(tmp_path / "raw", tmp_path / "out", card, workers=1, show_progress=False)
    assert len(calls) == 5 - 2 and res.pairs


def test_same_sequence_only_false_pairs_fragments_across_sequences(tmp_path, format_fixture):
    """7-Scenes' sequences of one scene share a world frame: with same_sequence_only = false an
    image also pairs with the other sequences' fragments of its split (ids name that sequence);
    the default (true, the reference) keeps pairs inside a sequence."""
    for seq in ("seq-01", "seq-02"):   # both train under the official table
        fixture_sequence(format_fixture, tmp_path / "raw" / "redkitchen" / seq, range(4))
    same = prepare(tmp_path / "raw", tmp_path / "same", card_with("7scenes", fragment_frames=2), workers=1,
                   show_progress=False).pairs
    cross = prepare(tmp_path / "raw", tmp_path / "cross", card_with("7scenes", fragment_frames=2, same_sequence_only=False),
                    workers=1, show_progress=False).pairs
    assert same and all(r["cloud_file"].split("/")[2] == r["sequence"] for r in same)
    across = [r for r in cross if r["cloud_file"].split("/")[2] != r["sequence"]]
    assert across and {r["pair_id"] for r in same} < {r["pair_id"] for r in cross}
    r = next(r for r in across if r["sequence"] == "seq-01")
    assert r["pair_id"] == f"redkitchen-seq-01-i{r['image_frame']:06d}-seq-02-c{r['cloud_frame']:06d}"
    # the same frames in both sequences: the cross pair's geometry is the in-sequence pair's
    twin = next(s for s in same if s["sequence"] == "seq-01" and s["image_frame"] == r["image_frame"]
                and s["cloud_frame"] == r["cloud_frame"])
    assert np.allclose(r["cloud_to_image"], twin["cloud_to_image"]) and r["overlap"] == twin["overlap"]
