"""Prediction may round differently than before, but never answer differently (issue 30).

The faster prediction paths (the convolutions fused into one product, the placement rewrite, the
relation layer's batched products) may change float rounding, and nothing more: with the pinned
weights, every source is the one the code before issue 30 (543c770) predicted and every target
lies within 1e-4 m of its target there, on blank dev and test and on labeled dev.
`tests/data/shipped-predictions-543c770.npz` holds those predictions, written by that commit's
`blockmover.predict.predict` over whole splits (`make_batch` of the split, the weights, each
dataset's table height) by `scripts/pin_predictions.py`. The pinned weights are `best` v6's,
kept in `tests/data/best-v6/`: later `best` weights have per-axis references, which the code
before the speed work cannot read, and the prediction paths guarded here are the same for both.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from blockmover.constants import LABELED_TABLE_Y, TABLE_Y

REFERENCE = Path(__file__).parent / "data" / "shipped-predictions-543c770.npz"
PINNED_WEIGHTS = Path(__file__).parent / "data" / "best-v6"  # a run folder: best.safetensors
TOLERANCE_METRES = 1e-4


@pytest.fixture(scope="module")
def shipped():
    from blockmover.evaluate import load_runs

    return load_runs([PINNED_WEIGHTS])


@pytest.mark.parametrize(
    "dataset, split", [("blank", "dev"), ("blank", "test"), ("labeled", "dev")]
)
def test_shipped_predictions_are_those_before_the_speed_work(
    shipped, data_dir, dataset, split
) -> None:
    from blockmover.data import load_split, make_batch
    from blockmover.predict import predict

    reference = np.load(REFERENCE)
    examples = load_split(split, data_dir, dataset=dataset)
    batch = make_batch(examples, shipped[0].vocab)
    table_y = LABELED_TABLE_Y if dataset == "labeled" else TABLE_Y
    found = predict(shipped, batch, table_y=table_y)
    np.testing.assert_array_equal(found.source, reference[f"{dataset}-{split}-source"])
    gap = np.abs(found.target - reference[f"{dataset}-{split}-target"]).max()
    assert gap <= TOLERANCE_METRES, f"a target moved {gap:.2e} m"


def test_one_instruction_at_a_time_is_the_batch(shipped, data_dir) -> None:
    """The path of `blockmover.load().predict` (a batch of one) gives each instruction the
    batch's source and, to rounding, its target."""
    from blockmover.api import BlockMover

    reference = np.load(REFERENCE)
    mover = BlockMover(shipped)
    from blockmover.data import load_split

    examples = load_split("test", data_dir)[:40]
    for i, ex in enumerate(examples):
        result = mover.predict(ex.world.tolist(), ex.instruction)
        assert result.source == reference["blank-test-source"][i]
        gap = np.abs(np.array(result.target) - reference["blank-test-target"][i]).max()
        assert gap <= TOLERANCE_METRES
