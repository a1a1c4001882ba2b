"""Trivial floors for Table 2, scored by the same metric code as every model (`metrics.py`).

- `board-centre`: every target is the board centre (0, 0.1, 0) m (the centre row of Bisk et al.
  2016's comparisons; test target mean 4.06). It predicts no source, so its metrics hold only
  the target keys.
- `random-source`: a source block drawn uniformly among the world's blocks. `source_acc` is the
  exact expectation, the mean over examples of 1 / n_blocks (0.1 on the blank data);
  `source_mean` and `source_median` are those of one seeded draw, whose own accuracy is
  `draw_source_acc`. It predicts no target, so its metrics hold only the source keys.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from blockmover.data import Example, load_split
from blockmover.metrics import example_errors, summarize

BOARD_CENTRE = (0.0, 0.1, 0.0)  # metres
TARGET_KEYS = ("target_mean", "target_median")
SOURCE_KEYS = ("source_acc", "source_mean", "source_median")


def padded_worlds(examples: list[Example]) -> tuple[np.ndarray, np.ndarray]:
    """The examples' worlds (E, N, 3) metres, zero-padded to the largest, and their block masks
    (E, N)."""
    blocks = max(len(ex.world) for ex in examples)
    worlds = np.zeros((len(examples), blocks, 3))
    mask = np.zeros((len(examples), blocks), dtype=bool)
    for row, ex in enumerate(examples):
        worlds[row, : len(ex.world)] = ex.world
        mask[row, : len(ex.world)] = True
    return worlds, mask


def _score(examples: list[Example], pred_source: np.ndarray, pred_target: np.ndarray) -> dict:
    """The five metrics of one set of predictions (worlds may differ in size)."""
    worlds, _ = padded_worlds(examples)
    true_source = np.array([ex.source for ex in examples])
    true_target = np.stack([ex.target for ex in examples])
    return summarize(example_errors(worlds, true_source, pred_source, true_target, pred_target))


def centre_floor(examples: list[Example]) -> dict[str, float]:
    """Target metrics of predicting the board centre for every instruction."""
    true_source = np.array([ex.source for ex in examples])
    centre = np.tile(BOARD_CENTRE, (len(examples), 1))  # (E, 3)
    metrics = _score(examples, true_source, centre)
    return {k: metrics[k] for k in TARGET_KEYS}


def random_source_floor(examples: list[Example], seed: int = 0) -> dict[str, float]:
    """Source metrics of a uniformly random source block (accuracy as its exact expectation)."""
    rng = np.random.default_rng(seed)
    drawn = np.array([rng.integers(len(ex.world)) for ex in examples])
    true_target = np.stack([ex.target for ex in examples])
    metrics = _score(examples, drawn, true_target)
    return {
        "source_acc": float(np.mean([1.0 / len(ex.world) for ex in examples])),
        "source_mean": metrics["source_mean"],
        "source_median": metrics["source_median"],
        "draw_source_acc": metrics["source_acc"],
    }


def floor_metrics(
    split: str, data_dir: str | Path | None = None, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Floor name -> its metrics on `split` (keys of `constants.METRIC_COLUMNS`, a subset each)."""
    examples = load_split(split, data_dir)
    return {
        "board-centre": centre_floor(examples),
        "random-source": random_source_floor(examples, seed),
    }
