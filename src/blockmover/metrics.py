"""The paper's metrics (section "Metrics"), in block lengths.

Source accuracy; mean and median distance between the predicted and the true source block (both
in the start state); mean and median distance between predicted and true target positions. And
their uncertainty: the test split is 80 moves of 9 instructions each, and the instructions of one
move share their world, source and target, so `bootstrap_moves` resamples moves, not instructions.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence

import numpy as np

from blockmover.constants import BLOCK_LENGTH


def example_errors(
    worlds: np.ndarray,
    true_source: np.ndarray,
    pred_source: np.ndarray,
    true_target: np.ndarray,
    pred_target: np.ndarray,
) -> dict[str, np.ndarray]:
    """Per-example errors. worlds (E, N, 3) metres; sources (E,); targets (E, 3) metres."""
    rows = np.arange(len(worlds))
    source_gap = worlds[rows, pred_source] - worlds[rows, true_source]  # (E, 3)
    return {
        "source_correct": (pred_source == true_source),
        "source_error": np.linalg.norm(source_gap, axis=-1) / BLOCK_LENGTH,
        "target_error": np.linalg.norm(pred_target - true_target, axis=-1) / BLOCK_LENGTH,
    }


def summarize(errors: dict[str, np.ndarray]) -> dict[str, float]:
    """The five numbers of the paper's tables (accuracy as a fraction)."""
    return {
        "source_acc": float(np.mean(errors["source_correct"])),
        "source_mean": float(np.mean(errors["source_error"])),
        "source_median": float(np.median(errors["source_error"])),
        "target_mean": float(np.mean(errors["target_error"])),
        "target_median": float(np.median(errors["target_error"])),
    }


def compute_metrics(worlds, true_source, pred_source, true_target, pred_target) -> dict[str, float]:
    return summarize(example_errors(worlds, true_source, pred_source, true_target, pred_target))


def bootstrap_moves(
    errors: Mapping[str, np.ndarray],
    moves: Sequence[Hashable],
    resamples: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, tuple[float, float]]:
    """Percentile bootstrap interval of source accuracy and target mean, resampling *moves*.

    `errors` holds per-example `source_correct` and `target_error` (metrics.example_errors);
    `moves[i]` names example i's move, e.g. (scene, start). Each resample draws as many moves as
    there are, with replacement, and scores all the instructions of the moves drawn.
    """
    ids: dict[Hashable, int] = {}
    index = np.array([ids.setdefault(m, len(ids)) for m in moves])  # (E,) move of each example
    counts = np.bincount(index, minlength=len(ids)).astype(np.float64)  # (M,)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(ids), size=(resamples, len(ids)))  # (R, M) moves drawn
    low, high = 100 * (1 - level) / 2, 100 * (1 + level) / 2
    intervals = {}
    for metric, key in (("source_acc", "source_correct"), ("target_mean", "target_error")):
        sums = np.bincount(index, weights=np.asarray(errors[key], np.float64), minlength=len(ids))
        stats = sums[draws].sum(1) / counts[draws].sum(1)  # (R,)
        lo, hi = np.percentile(stats, [low, high])
        intervals[metric] = (float(lo), float(hi))
    return intervals
