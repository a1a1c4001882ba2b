"""Seed-paired comparison of two sets of runs on a probe file, with a bootstrap over worlds.

    python scripts/compare_probes.py RUNS/best RUNS/ext [--seeds 0-4] [--file F]
    python scripts/compare_probes.py KFOLD/best KFOLD/ext --folds 4 [--seeds 0] [--file F]

Runs are named as for `compare_runs.py`. Without `--folds` each run is scored on the probes of
dev worlds; with `--folds K` run `PREFIX-foldF-S` is scored on the probes of the train scenes
its fold held out (`data.split_folds`), so every train-world probe is scored by a model that
never saw its world (nor, then, templated sentences in it). `--file` defaults to the shipped
probe set; `src/blockmover/probes-paraphrased.jsonl` holds the same questions in phrasings that
no training grammar has. The difference B - A per probe is averaged over seeds and its 95%
intervals resample start states (the probes of one world state together) and scenes, 2000
times (`metrics.bootstrap_moves`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from compare_runs import run, seeds_of  # the same seed ranges and entry point

from blockmover.api import load
from blockmover.data import load_split, split_folds
from blockmover.metrics import bootstrap_moves
from blockmover.probes import SHIPPED, Probe, probe_errors, read_probes
from blockmover.tables import mean_std


def errors_of(run: str, probes: list[Probe]) -> dict[str, np.ndarray]:
    """(P,) source correct and target distance (block lengths) of one run on `probes`."""
    source, dist = probe_errors(probes, load(run).predict_many)
    return {"source_correct": source, "target_error": dist}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="the baseline runs' prefix")
    parser.add_argument("b", help="the candidate runs' prefix")
    parser.add_argument("--seeds", default="0-4", help="a range, e.g. 0-4")
    parser.add_argument("--folds", type=int, default=0, help="k-fold runs PREFIX-foldF-S")
    parser.add_argument("--file", type=Path, default=SHIPPED, help="a probe JSONL file")
    args = parser.parse_args()
    seeds = seeds_of(args.seeds)
    probes = read_probes(args.file)
    if args.folds:  # fold f's runs answer the probes of the train scenes fold f held out
        train = load_split("train")
        held = [
            {ex.scene for ex in split_folds(train, args.folds, f)[1]} for f in range(args.folds)
        ]
        parts = [[p for p in probes if p.split == "train" and p.scene in h] for h in held]
        names = [[f"{{}}-fold{f}-{s}" for f in range(args.folds)] for s in seeds]
    else:
        parts = [[p for p in probes if p.split == "dev"]]
        names = [[f"{{}}-{s}"] for s in seeds]
    ordered = [p for part in parts for p in part]
    scored = {
        prefix: [
            {
                key: np.concatenate(
                    [
                        errors_of(n.format(prefix), part)[key]
                        for n, part in zip(row, parts, strict=True)
                    ]
                )
                for key in ("source_correct", "target_error")
            }
            for row in names
        ]
        for prefix in (args.a, args.b)
    }
    report: dict = {"file": str(args.file), "probes": len(ordered), "seeds": seeds}
    for prefix, runs in scored.items():
        report[prefix] = {
            "source_acc": mean_std([float(r["source_correct"].mean()) for r in runs]),
            "target_mean": mean_std([float(r["target_error"].mean()) for r in runs]),
        }
    a, b = scored[args.a], scored[args.b]
    difference = {
        key: np.mean(
            [y[key].astype(float) - x[key].astype(float) for x, y in zip(a, b, strict=True)], axis=0
        )
        for key in ("source_correct", "target_error")
    }  # (P,) seed-averaged B - A
    worlds = bootstrap_moves(difference, [(p.scene, p.start) for p in ordered], resamples=2000)
    scenes = bootstrap_moves(difference, [p.scene for p in ordered], resamples=2000)
    report["b_minus_a"] = {
        metric: [float(difference[key].mean()), worlds[metric], scenes[metric]]
        for metric, key in (("source_acc", "source_correct"), ("target_mean", "target_error"))
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    run(main)
