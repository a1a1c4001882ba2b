"""Held-out learning curves of k-fold runs, from their metrics logs alone.

    python scripts/fold_curves.py KFOLD/full KFOLD/best --folds 4 [--seed 0]

For each prefix, the runs `PREFIX-foldF-S` (F = 0..folds-1) are read and, per epoch, the
held-out source accuracy and target mean are averaged over the folds, weighted by each fold's
instruction count (their `dev_*` columns: a k-fold run's "dev" is its held-out fold). The last
two lines per prefix compare the epoch the selection score picked (optimistic: chosen on the
fold it is scored on) with the last epoch (no choice made).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from blockmover.checkpoint import read_metrics
from blockmover.data import load_split, split_folds


def fold_sizes(folds: int) -> list[int]:
    train = load_split("train")
    return [len(split_folds(train, folds, f)[1]) for f in range(folds)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("prefixes", nargs="+", help="e.g. runs-kfold/best")
    parser.add_argument("--folds", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    weights = np.array(fold_sizes(args.folds), dtype=float)
    weights /= weights.sum()
    report = {}
    for prefix in args.prefixes:
        logs = [read_metrics(Path(f"{prefix}-fold{f}-{args.seed}")) for f in range(args.folds)]
        epochs = min(len(log) for log in logs)
        acc = np.array([[r["dev_source_acc"] for r in log[:epochs]] for log in logs])  # (F, T)
        tgt = np.array([[r["dev_target_mean"] for r in log[:epochs]] for log in logs])  # (F, T)
        chosen = [max(i for i, r in enumerate(log) if r["best"]) for log in logs]
        report[prefix] = {
            "epochs": epochs,
            "source_acc": np.round(weights @ acc, 4).tolist(),
            "target_mean": np.round(weights @ tgt, 3).tolist(),
            "selected_epochs": chosen,
            "selected": [
                float(weights @ acc[np.arange(args.folds), chosen]),
                float(weights @ tgt[np.arange(args.folds), chosen]),
            ],
            "last": [float(weights @ acc[:, -1]), float(weights @ tgt[:, -1])],
        }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
