"""Yardsticks for the Bisk et al. (2016) rows of Table 2: position predictors with no
grounding at all, scored by the project's metric code, to tell what the published 9-10% source
accuracy and ~3.5-block source distances can come from.

    python -m blockmover.experiments.yardsticks [--splits dev test] [--lambdas 1 10 100 1000]

Each predictor guesses a source *position* and a target position; its source block is the
block nearest the guessed position (how an xyz-predicting baseline gets a block). Two source
distances are printed: `source_mean`/`source_median`, from the nearest block to the gold block
(docs/design.md's metric, what Table 2 reports for our baselines), and `position_mean`/`position_median`,
from the guessed position itself to the gold block, unsnapped (how the original's
`Evaluation.java` scores a predicted source position; docs/deviations.md).

- `centroid`: the mean of the world's blocks, for the source and the target (its source block
  is the world's most central block).
- `centroid+bow`: the centroid plus an offset from a bag-of-words ridge regression (binary word
  indicators of train's vocabulary and a bias, fitted on train), one for the source and one for
  the target. It reads words only: it knows "left" moves things left, never which block is meant.
  Its ridge strength is the one of `--lambdas` with the lowest dev `position_mean` (source) and
  dev `target_mean` (target); it is chosen on dev before any other split is scored.

Nothing is trained by gradient and no setting is chosen on test. Prints one JSON line per
(predictor, split). Distances in block lengths, accuracy a fraction.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from blockmover.constants import BLOCK_LENGTH
from blockmover.data import Example, load_split, tokenize
from blockmover.experiments.floors import padded_worlds
from blockmover.metrics import example_errors, summarize


def centroids(worlds: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The mean block position of each world: (E, 3) metres."""
    return (worlds * mask[..., None]).sum(1) / mask.sum(1, keepdims=True)


def nearest_block(worlds: np.ndarray, mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The index of each world's block nearest its point (E, 3): (E,)."""
    gaps = np.linalg.norm(worlds - points[:, None, :], axis=-1)  # (E, N)
    return np.where(mask, gaps, np.inf).argmin(1)


def bag_of_words(examples: list[Example], vocab: dict[str, int]) -> np.ndarray:
    """Binary word indicators over `vocab` and a bias column: (E, V + 1)."""
    features = np.zeros((len(examples), len(vocab) + 1))
    features[:, -1] = 1.0
    for row, ex in enumerate(examples):
        for word in tokenize(ex.instruction):
            if word in vocab:
                features[row, vocab[word]] = 1.0
    return features


def ridge(features: np.ndarray, values: np.ndarray, strength: float) -> np.ndarray:
    """argmin_W |features W - values|^2 + strength |W|^2 (the bias unpenalised): (V + 1, 3)."""
    penalty = np.eye(features.shape[1]) * strength
    penalty[-1, -1] = 0.0
    return np.linalg.solve(features.T @ features + penalty, features.T @ values)


def score(examples: list[Example], source_point: np.ndarray, target: np.ndarray) -> dict:
    """The five metrics of a guessed source position and target (E, 3) metres, plus the
    unsnapped source position's distances to the gold block."""
    worlds, mask = padded_worlds(examples)
    gold_source = np.array([ex.source for ex in examples])
    gold_target = np.stack([ex.target for ex in examples])
    picked = nearest_block(worlds, mask, source_point)
    metrics = summarize(example_errors(worlds, gold_source, picked, gold_target, target))
    rows = np.arange(len(examples))
    position = np.linalg.norm(source_point - worlds[rows, gold_source], axis=-1) / BLOCK_LENGTH
    metrics |= {
        "position_mean": float(position.mean()),
        "position_median": float(np.median(position)),
    }
    return {k: round(v, 4) for k, v in metrics.items()}


def gold_offsets(examples: list[Example]) -> tuple[np.ndarray, np.ndarray]:
    """Gold source position and target minus the world's centroid: two (E, 3) metres."""
    worlds, mask = padded_worlds(examples)
    centre = centroids(worlds, mask)
    rows = np.arange(len(examples))
    source = worlds[rows, [ex.source for ex in examples]]
    return source - centre, np.stack([ex.target for ex in examples]) - centre


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--splits", nargs="+", default=["dev", "test"])
    parser.add_argument("--lambdas", nargs="+", type=float, default=[1.0, 10.0, 100.0, 1000.0])
    args = parser.parse_args(argv)

    train = load_split("train")
    words = sorted({w for ex in train for w in tokenize(ex.instruction)})
    vocab = {w: i for i, w in enumerate(words)}
    train_source, train_target = gold_offsets(train)
    train_features = bag_of_words(train, vocab)
    fits = {
        lam: (ridge(train_features, train_source, lam), ridge(train_features, train_target, lam))
        for lam in args.lambdas
    }

    def guesses(examples: list[Example], lam: float) -> tuple[np.ndarray, np.ndarray]:
        worlds, mask = padded_worlds(examples)
        centre = centroids(worlds, mask)
        features = bag_of_words(examples, vocab)
        source_fit, target_fit = fits[lam]
        return centre + features @ source_fit, centre + features @ target_fit

    dev = load_split("dev")
    by_lambda = {lam: score(dev, *guesses(dev, lam)) for lam in args.lambdas}
    source_lam = min(args.lambdas, key=lambda lam: by_lambda[lam]["position_mean"])
    target_lam = min(args.lambdas, key=lambda lam: by_lambda[lam]["target_mean"])
    print(
        json.dumps({"chosen_on": "dev", "source_lambda": source_lam, "target_lambda": target_lam})
    )

    for split in args.splits:
        examples = load_split(split)
        centre = centroids(*padded_worlds(examples))
        source_guess, _ = guesses(examples, source_lam)
        _, target_guess = guesses(examples, target_lam)
        rows_out = {
            "centroid": score(examples, centre, centre),
            "centroid+bow": score(examples, source_guess, target_guess),
        }
        for name, metrics in rows_out.items():
            print(json.dumps({"predictor": name, "split": split, **metrics}))


if __name__ == "__main__":
    main()
