"""Shared test helpers: where the shared data lives, and small protocol cards for tiny datasets."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import traceback
from pathlib import Path
from typing import Any, Callable

import pytest
import tomllib
from filelock import FileLock  # (torch requires filelock)

from i2pbench.protocol import Protocol, load_protocol

REPO = Path(__file__).resolve().parents[1]

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `pytest -n 2` (scripts/test.sh) runs two workers on a two-core machine: one thread each, for
    # torch here and for every subprocess a test starts, or the two oversubscribe the cores
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
SHARED = Path(os.environ.get("I2PBENCH_SHARED", REPO.parent / "shared"))
REDKITCHEN = SHARED / "data" / "7scenes-redkitchen"
FORMAT_FIXTURE = SHARED / "data" / "7scenes-format-fixture"


def cli(*args) -> subprocess.CompletedProcess:
    """``i2pbench ARGS`` run in this process, as a finished process (return code, stdout).

    The command line a user types, without the ~7 s a new process spends importing torch and
    torch._dynamo (which the optimiser imports). An exception that escapes the command is a bug
    the tests look for: its traceback is appended to stdout, after the word "Traceback".
    """
    from typer.testing import CliRunner

    from i2pbench.cli import app

    argv = [str(a) for a in args]
    res = CliRunner().invoke(app, argv)
    out = res.output
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        out += "\nTraceback (in-process):\n" + "".join(traceback.format_exception(res.exception))
    return subprocess.CompletedProcess(argv, res.exit_code, out, "")


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data not found at {path} (set I2PBENCH_SHARED to the shared/ folder)")
    return path


@pytest.fixture
def format_fixture() -> Path:
    return need(FORMAT_FIXTURE)


@pytest.fixture
def redkitchen() -> Path:
    return need(REDKITCHEN)


def free_port() -> int:
    """A TCP port nobody listens on now (for torchrun's rendezvous; a fixed one collides between runs)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def card_with(name: str, **pairs_overrides) -> Protocol:
    """A shipped card with some ``[pairs]`` values replaced (for tiny test datasets)."""
    base = load_protocol(name)
    data = tomllib.loads(base.source_text)
    data["pairs"].update(pairs_overrides)
    return Protocol(base.name, base.version, data, base.source_text)


def built_once(tmp_path_factory, name: str, build: Callable[[Path], Any], encode: Callable[[Any], Any] = lambda v: v,
               decode: Callable[[Any], Any] = lambda v: v):
    """``build(folder)``'s value, built once per test run.

    Under pytest-xdist every worker runs the session fixtures of its own; the data they prepare is
    the same, so the first worker to ask builds it in a folder beside the workers' own and writes
    ``encode(value)`` as JSON, and the others wait on a file lock and ``decode`` it. Tests that
    change the data work on a copy (and leave out ``cache/``, which any evaluation may be filling).
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return build(tmp_path_factory.mktemp(name))
    base = tmp_path_factory.getbasetemp().parent      # the run's folder, above popen-gw0, popen-gw1
    folder, result = base / f"shared-{name}", base / f"shared-{name}.json"
    with FileLock(str(base / f"shared-{name}.lock")):
        if result.is_file():
            return decode(json.loads(result.read_text()))
        shutil.rmtree(folder, ignore_errors=True)     # a worker that failed half-way
        folder.mkdir()
        value = build(folder)
        result.write_text(json.dumps(encode(value)))
        return value


def _prepared(value) -> dict:
    return {"out": str(value.out), "summary": value.summary, "pairs": value.pairs}


def _prepare_result(d: dict):
    from i2pbench.prepare import PrepareResult

    return PrepareResult(Path(d["out"]), d["summary"], d["pairs"])


@pytest.fixture(scope="session")
def tiny_synthetic(tmp_path_factory):
    """One room, two sequences of 50 frames, rendered and prepared once per test run.

    Returns:
        (root, render stats, PrepareResult); raw frames in root/raw, prepared data in root/out.
    """
    from i2pbench.datasets.synthetic import SyntheticConfig, render_dataset
    from i2pbench.prepare import prepare

    def build(root: Path):
        cfg = SyntheticConfig(scenes=1, sequences_per_scene=2, frames_per_sequence=50, seed=3)
        stats = render_dataset(root / "raw", cfg, workers=2)
        res = prepare(root / "raw", root / "out", load_protocol("synthetic"), workers=2, show_progress=False)
        return root, stats, res

    return built_once(tmp_path_factory, "synthetic", build,
                      lambda v: [str(v[0]), v[1], _prepared(v[2])],
                      lambda d: (Path(d[0]), d[1], _prepare_result(d[2])))


@pytest.fixture(scope="session")
def many_pairs(tiny_synthetic, tmp_path_factory):
    """The tiny synthetic frames prepared with 5-frame windows: many test pairs (kill / resume,
    several-scene and RANSAC-order tests)."""
    from i2pbench.prepare import prepare

    raw = tiny_synthetic[0] / "raw"
    return built_once(tmp_path_factory, "many", lambda folder: prepare(
        raw, folder / "out", card_with("synthetic", fragment_frames=5), workers=2, show_progress=False),
        _prepared, _prepare_result)


@pytest.fixture(scope="session")
def real_mini(tmp_path_factory):
    """The shared 600 real frames prepared with the 7scenes-mini card, once per test run."""
    from i2pbench.prepare import prepare

    raw = need(REDKITCHEN)
    return built_once(tmp_path_factory, "mini", lambda folder: prepare(
        raw, folder / "out", load_protocol("7scenes-mini"), workers=2, show_progress=False),
        _prepared, _prepare_result)


MATR_FIXTURE = SHARED / "fixtures" / "matr-reference"


@pytest.fixture(scope="session")
def matr_fixture():
    """(state_dict, input.npz, outputs.npz) of the reference 2D3D-MATR fixture; skips without it."""
    import numpy as np
    import torch

    need(MATR_FIXTURE / "state_dict.pt")
    sd = torch.load(MATR_FIXTURE / "state_dict.pt", map_location="cpu")
    return sd.get("model", sd), np.load(MATR_FIXTURE / "input.npz"), np.load(MATR_FIXTURE / "outputs.npz")


def as_tensor(x):
    """numpy -> torch, int32 index tables widened to int64 (torch indexing wants long)."""
    import numpy as np
    import torch

    x = np.asarray(x)
    return torch.from_numpy(x.astype(np.int64) if x.dtype == np.int32 else x)
