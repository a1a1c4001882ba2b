"""An ensemble of seeds against one seed on the scene-grouped k-fold (research/best-v10-rule.md).

    python research/ensemble_kfold.py K/e30 --folds 4 --members 0,1,2 --baseline 0 \
        --mirror-average sides [--probes --file F]

Fold F's ensemble is the runs `PREFIX-foldF-S` for each member seed S (`evaluate.load_runs`:
probabilities averaged, targets' mean), the baseline the run `PREFIX-foldF-BASELINE` alone;
both answer fold F's held-out sentences (or the probes of its held-out scenes), so every
train-world sentence is answered by models that never saw its world. Prints the same lines as
`blockmover compare` (`compare.summary`): ensemble - baseline with 95% intervals over moves (or
start states) and over scenes.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from blockmover.api import load
from blockmover.data import load_split, split_folds
from blockmover.evaluate import evaluate_members, load_runs
from blockmover.experiments.compare import (
    KEYS,
    RESAMPLES,
    concatenated,
    paired_difference,
    probe_errors_of,
    summary,
)
from blockmover.experiments.tables import Scored, run_errors
from blockmover.metrics import bootstrap_moves
from blockmover.probes import Probe, probe_errors, read_probes


def ensemble_heldout(runs: list[str], mirror_average: str | None) -> Scored:
    """One fold's ensemble on its held-out sentences."""
    result = evaluate_members(load_runs(runs, mirror_average=mirror_average), "heldout")
    moves = [(ex.scene, ex.start) for ex in result.examples]
    return Scored(dict(result.metrics), result.errors, moves)


def crowd(prefix: str, folds: int, members: list[int], baseline: int, mirror: str) -> dict:
    names = {"a": f"{prefix} seed {baseline}", "b": f"{prefix} seeds {members} as one"}
    a = concatenated(
        [
            run_errors(f"{prefix}-fold{f}-{baseline}", "heldout", mirror_average=mirror)
            for f in range(folds)
        ]
    )
    b = concatenated(
        [ensemble_heldout([f"{prefix}-fold{f}-{s}" for s in members], mirror) for f in range(folds)]
    )
    if a.moves != b.moves:
        raise ValueError("the two sides were scored on different examples")
    difference = paired_difference([a.errors], [b.errors])
    moves = bootstrap_moves(difference, a.moves, resamples=RESAMPLES)
    scenes = bootstrap_moves(difference, [s for s, _ in a.moves], resamples=RESAMPLES)
    report: dict[str, Any] = {"split": "heldout", "seeds": [baseline], "folds": folds}
    for side, scored in (("a", a), ("b", b)):
        report[names[side]] = {m: (scored.metrics[m], None) for m, _ in KEYS}
    report["b_minus_a"] = {m: [float(difference[k].mean()), moves[m]] for m, k in KEYS}
    report["b_minus_a_scene_interval"] = {m: scenes[m] for m, _ in KEYS}
    return report


def probes(
    prefix: str, folds: int, members: list[int], baseline: int, mirror: str, file: Path
) -> dict:
    everything = read_probes(file)
    train = load_split("train")
    held = [{ex.scene for ex in split_folds(train, folds, f)[1]} for f in range(folds)]
    parts: list[list[Probe]] = [
        [p for p in everything if p.split == "train" and p.scene in h] for h in held
    ]
    ordered = [p for part in parts for p in part]
    a_runs = [
        probe_errors_of(f"{prefix}-fold{f}-{baseline}", parts[f], mirror) for f in range(folds)
    ]
    b_runs = []
    for f in range(folds):
        model = load([f"{prefix}-fold{f}-{s}" for s in members], mirror_average=mirror)
        source, dist = probe_errors(parts[f], model.predict_many)
        b_runs.append({"source_correct": source, "target_error": dist})
    a = {k: np.concatenate([r[k] for r in a_runs]) for _, k in KEYS}
    b = {k: np.concatenate([r[k] for r in b_runs]) for _, k in KEYS}
    difference = paired_difference([a], [b])
    worlds = bootstrap_moves(difference, [(p.scene, p.start) for p in ordered], RESAMPLES)
    scenes = bootstrap_moves(difference, [p.scene for p in ordered], resamples=RESAMPLES)
    report: dict[str, Any] = {"file": str(file), "probes": len(ordered), "seeds": [baseline]}
    report[f"{prefix} seed {baseline}"] = {m: (float(a[k].mean()), None) for m, k in KEYS}
    report[f"{prefix} seeds {members} as one"] = {m: (float(b[k].mean()), None) for m, k in KEYS}
    report["b_minus_a"] = {m: [float(difference[k].mean()), worlds[m], scenes[m]] for m, k in KEYS}
    return report


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("prefix")
    parser.add_argument("--folds", type=int, default=4)
    parser.add_argument("--members", default="0,1,2")
    parser.add_argument("--baseline", type=int, default=0)
    parser.add_argument("--mirror-average", default="sides")
    parser.add_argument("--probes", action="store_true")
    parser.add_argument("--file", type=Path)
    args = parser.parse_args()
    seeds = [int(s) for s in args.members.split(",")]
    if args.probes:
        report = probes(
            args.prefix, args.folds, seeds, args.baseline, args.mirror_average, args.file
        )
    else:
        report = crowd(args.prefix, args.folds, seeds, args.baseline, args.mirror_average)
    print("\n".join(summary(report)))
