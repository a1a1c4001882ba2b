"""The paper's metrics (section "Metrics"), in block lengths.

Source accuracy; mean and median distance between the predicted and the true source block (both
in the start state); mean and median distance between predicted and true target positions.
"""

from __future__ import annotations

import numpy as np

from blockmover.constants import BLOCK_LENGTH, METRIC_COLUMNS

METRIC_NAMES = METRIC_COLUMNS  # the five metrics, in the paper's column order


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
