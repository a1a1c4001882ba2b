"""Shared fixtures and fakes: the real data folder, the tests' one Ray, the fake predictor of the
server tests.

Tiny configs and synthetic worlds are plain functions in `toys.py`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import pytest
import torch

from blockmover.constants import BLOCK_LENGTH

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "bisk2016"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The Bisk 2016 files: $BLOCKMOVER_DATA, else ../shared/data/bisk2016."""
    path = Path(os.environ.get("BLOCKMOVER_DATA") or DEFAULT_DATA)
    if not (path / "trainset_blank.json.gz").exists():
        pytest.skip(f"the Bisk 2016 data is not at {path}; set BLOCKMOVER_DATA")
    return path


@pytest.fixture(scope="session")
def ray_cluster():
    """The test session's one Ray, started at the first test that needs it: a head node without
    CPUs and one node of 2 CPUs, as a `ray.cluster_utils.Cluster`, so that the multi-node test
    can add and remove nodes. This process is connected to it, so `reproduce` and `sweep` called
    here find it open and use it; a subprocess joins it with its address."""
    import logging

    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    store = 100 * 2**20  # bytes per node: the tests move small dicts only
    cluster = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 0, "object_store_memory": store, "include_dashboard": False},
    )
    cluster.add_node(num_cpus=2, object_store_memory=store)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, logging_level=logging.WARNING, log_to_driver=False)
    try:
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()


def pytest_configure(config: pytest.Config) -> None:
    # One intra-op thread: the test models are tiny, and on a busy 2-core machine two threads
    # spin against other processes (the overfitting test takes minutes instead of seconds).
    torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


class FakePredictor:
    """The server's Predictor without a model. Source: the block with the largest x (P 0.9);
    reference: the block with the smallest z (P 0.6); target: the source plus one block length
    in x, placed where it is (`placed_target` equals `target`). Instructions containing 'fail:value' / 'fail:crash' / 'fail:type' / 'fail:nan' / 'fail:nan-extra' make it
    misbehave in the ways a real model might. `calls` records every request, `readouts` the
    read-out each one named (None: none)."""

    readout = "expectation"

    def __init__(self, max_blocks: int = 20) -> None:
        self.max_blocks = max_blocks
        self.calls: list[tuple[list[list[float]], str]] = []
        self.readouts: list[str | None] = []

    def predict(
        self,
        world: list[list[float]],
        instruction: str,
        labels: list[str] | None = None,
        readout: str | None = None,
    ) -> dict:
        self.calls.append((world, instruction))
        self.readouts.append(readout)
        if "fail:value" in instruction:
            raise ValueError("this model only takes blocks on the table")
        if "fail:crash" in instruction:
            raise RuntimeError("secret internal detail")
        if "fail:type" in instruction:
            return {"source": object()}
        n = len(world)
        source = max(range(n), key=lambda i: world[i][0])
        reference = min(range(n), key=lambda i: world[i][2])

        def peaked(chosen: int, p: float) -> list[float]:
            return [1.0] if n == 1 else [p if i == chosen else (1 - p) / (n - 1) for i in range(n)]

        x, y, z = world[source]
        words = instruction.split()
        result: dict[str, Any] = {
            "source": source,
            "source_probs": peaked(source, 0.9),
            "reference": reference,
            "reference_probs": peaked(reference, 0.6),
            "offset": [BLOCK_LENGTH, 0.0, 0.0],
            "target": [x + BLOCK_LENGTH, y, z],
            "placed_target": [x + BLOCK_LENGTH, y, z],
            "readout": readout or self.readout,
            "unknown_words": [w for w in words if w.startswith("zz")],
            "source_word_weights": [[w, 1.0 / (1 + i)] for i, w in enumerate(words)],
        }
        if "fail:nan-extra" in instruction:
            result["source_word_weights"][0][1] = math.inf
        elif "fail:nan" in instruction:
            result["offset"] = [math.nan, 0.0, 0.0]
        return result


@pytest.fixture(scope="session")
def fake_predictor() -> type[FakePredictor]:
    """The FakePredictor class: call it (optionally with max_blocks) for a fresh one."""
    return FakePredictor
