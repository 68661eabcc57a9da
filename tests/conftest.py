"""Shared test helpers: where the shared data lives, and small protocol cards for tiny datasets."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import tomllib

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


@pytest.fixture(scope="session")
def tiny_synthetic(tmp_path_factory):
    """One room, two sequences of 50 frames, rendered and prepared once per test session.

    Returns:
        (root, render stats, PrepareResult); raw frames in root/raw, prepared data in root/out.
    """
    from i2pbench.datasets.synthetic import SyntheticConfig, render_dataset
    from i2pbench.prepare import prepare

    cfg = SyntheticConfig(scenes=1, sequences_per_scene=2, frames_per_sequence=50, seed=3)
    root = tmp_path_factory.mktemp("synthetic")
    stats = render_dataset(root / "raw", cfg, workers=2)
    res = prepare(root / "raw", root / "out", load_protocol("synthetic"), workers=2, show_progress=False)
    return root, stats, res


@pytest.fixture(scope="session")
def many_pairs(tiny_synthetic, tmp_path_factory):
    """The tiny synthetic frames prepared with 5-frame windows: many test pairs (kill / resume,
    several-scene and RANSAC-order tests)."""
    from i2pbench.prepare import prepare

    root = tiny_synthetic[0]
    return prepare(root / "raw", tmp_path_factory.mktemp("many") / "out", card_with("synthetic", fragment_frames=5),
                   workers=2, show_progress=False)


@pytest.fixture(scope="session")
def real_mini(tmp_path_factory):
    """The shared 600 real frames prepared with the 7scenes-mini card, once per session."""
    from i2pbench.prepare import prepare

    out = tmp_path_factory.mktemp("mini") / "out"
    return prepare(need(REDKITCHEN), out, load_protocol("7scenes-mini"), workers=2, show_progress=False)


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
