"""The paper's metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from blockmover.metrics import compute_metrics

L = 0.1524


def test_metrics_hand_computed():
    worlds = np.array([[[0, 0, 0], [3 * L, 0, 4 * L]]] * 4, dtype=float)  # blocks 5 lengths apart
    true_source = np.array([0, 0, 1, 1])
    pred_source = np.array([0, 1, 1, 0])
    true_target = np.zeros((4, 3))
    pred_target = np.array([[L, 0, 0], [2 * L, 0, 0], [0, 3 * L, 4 * L], [0, 0, 10 * L]])
    m = compute_metrics(worlds, true_source, pred_source, true_target, pred_target)
    assert m["source_acc"] == 0.5
    assert m["source_mean"] == pytest.approx(2.5)  # 0, 5, 0, 5
    assert m["source_median"] == pytest.approx(2.5)  # mean of the middle two: 0 and 5
    assert m["target_mean"] == pytest.approx((1 + 2 + 5 + 10) / 4)
    assert m["target_median"] == pytest.approx(3.5)
