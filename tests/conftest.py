"""Shared test helpers: where the shared data lives, and small protocol cards for tiny datasets."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

from i2pbench.protocol import Protocol, load_protocol

REPO = Path(__file__).resolve().parents[1]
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


def card_with(name: str, **pairs_overrides) -> Protocol:
    """A shipped card with some ``[pairs]`` values replaced (for tiny test datasets)."""
    base = load_protocol(name)
    data = tomllib.loads(base.source_text)
    data["pairs"].update(pairs_overrides)
    return Protocol(base.name, base.version, data, base.source_text)
