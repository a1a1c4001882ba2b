"""Target error on the crowd's held-out k-fold sentences by kind of sentence, split by whether
the gold target touches a block (`compare.touches_a_block`). Decides nothing: it says where the
target mean is lost.

    python research/crowd_target_kinds.py K/e30 0-2

reads the fold runs `K/e30-foldF-S` of those seeds as one model, each world read both ways.
A sentence is of every kind whose pattern it matches (so the kinds overlap).
"""

import re
import sys

import numpy as np

from blockmover.data import load_split, split_folds
from blockmover.experiments.compare import concatenated, model_errors, touches_a_block
from blockmover.experiments.kfold import seeds_of

FOLDS = 4
NUMBER = r"\b(one|two|three|four|five|six|[1-9]|half)\s+"
KINDS = {
    "a number of spaces or blocks": NUMBER + r"(space|spaces|block|blocks|units|squares|lengths)\b",
    "between": r"\bbetween\b",
    "corner": r"\bcorner\b",
    "edge or side of the table": r"\b(edge|side) of the (table|board|grid|screen)\b",
    "middle or centre": r"\b(middle|center|centre)\b",
    "row, line, column, aligned": r"\b(row|line|column|aligned|align|level with|in line)\b",
    "diagonal": r"\bdiagonal",
    "on top, stack, tower": r"\b(on top|stack|tower)\b",
}


def main(prefix: str, seeds: list[int]) -> None:
    train = load_split("train")
    examples = [ex for f in range(FOLDS) for ex in split_folds(train, FOLDS, f)[1]]
    runs = [[f"{prefix}-fold{f}-{s}" for s in seeds] for f in range(FOLDS)]
    scored = concatenated([model_errors(r, "heldout", mirror_average="sides") for r in runs])
    error = scored.errors["target_error"]  # (E,) block lengths
    touches = touches_a_block("heldout", FOLDS)  # (E,)
    text = [ex.instruction.lower() for ex in examples]
    kinds = {k: np.array([bool(re.search(p, t)) for t in text]) for k, p in KINDS.items()}
    for group, mask in (("touches no block", ~touches), ("touches a block", touches)):
        print(f"{group}: {mask.sum()} sentences, target mean {error[mask].mean():.2f}")
        for kind, matches in kinds.items():
            m = matches & mask
            share = m.sum() / mask.sum()
            print(f"  {kind:30s} {m.sum():5d} ({share:.0%})  mean {error[m].mean():.2f}")
        other = ~np.any(list(kinds.values()), axis=0) & mask
        print(f"  {'none of these':30s} {other.sum():5d}        mean {error[other].mean():.2f}")


if __name__ == "__main__":
    main(sys.argv[1], seeds_of(sys.argv[2]))
