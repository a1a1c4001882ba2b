"""Shared fixtures: the real data folder, tiny synthetic worlds, a tiny config."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "bisk2016"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The Bisk 2016 files: $BLOCKMOVER_DATA, else ../shared/data/bisk2016."""
    path = Path(os.environ.get("BLOCKMOVER_DATA") or DEFAULT_DATA)
    if not (path / "trainset_blank.json.gz").exists():
        pytest.skip(f"the Bisk 2016 data is not at {path}; set BLOCKMOVER_DATA")
    return path


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)
