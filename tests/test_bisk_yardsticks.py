"""`blockmover.experiments.yardsticks`: the language-blind position predictors that put the
published Bisk et al. rows in context."""

from __future__ import annotations

import numpy as np

from blockmover.constants import BLOCK_LENGTH
from blockmover.data import Example
from blockmover.experiments import yardsticks


def example(world: list[list[float]], source: int, target: list[float], text: str) -> Example:
    return Example("s", 0, 0, text, np.array(world), source, np.array(target))


def test_the_nearest_block_skips_padding_and_the_centroid_counts_real_blocks_only() -> None:
    worlds = np.array([[[0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]]])  # the third slot is padding
    mask = np.array([[True, True, False]])
    np.testing.assert_allclose(yardsticks.centroids(worlds, mask), [[0.5, 0, 0]])
    assert yardsticks.nearest_block(worlds, mask, np.array([[0.1, 0, 0]]))[0] == 0
    assert yardsticks.nearest_block(worlds, mask, np.array([[0.9, 0, 0]]))[0] == 1


def test_a_strong_ridge_keeps_only_the_unpenalised_bias_and_a_weak_one_fits() -> None:
    features = np.array([[1.0, 0, 1], [0.0, 1, 1], [1.0, 1, 1]])  # two words and the bias
    values = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0.0, 0, 0]])
    strong = features @ yardsticks.ridge(features, values, 1e9)
    np.testing.assert_allclose(strong, np.tile(values.mean(0), (3, 1)), atol=1e-6)
    weak = features @ yardsticks.ridge(features, values, 1e-9)
    np.testing.assert_allclose(weak, values, atol=1e-6)


def test_a_guess_on_a_block_scores_the_same_snapped_and_unsnapped() -> None:
    examples = [
        example([[0, 0, 0], [0.3048, 0, 0]], 1, [0, 0, 0.1524], "left"),
        example([[0, 0, 0], [0, 0, 0.4572]], 0, [0.1524, 0, 0], "right"),
    ]
    guess = np.array([[0.0, 0, 0], [0.0, 0, 0]])  # block 0 in both worlds
    metrics = yardsticks.score(examples, guess, guess)
    assert metrics["source_acc"] == 0.5
    assert metrics["source_mean"] == metrics["position_mean"] == round((2 + 0) / 2, 4)
    assert metrics["target_mean"] == round(0.1524 / BLOCK_LENGTH, 4)
