"""Seed-paired comparison of two sets of runs on one split, with a bootstrap over moves.

    python scripts/compare_runs.py RUNS/full RUNS/best [--split dev] [--seeds 0-4]
    python scripts/compare_runs.py KFOLD/full KFOLD/best --folds 4 [--seeds 0]

`RUNS/full` names the runs `RUNS/full-0`, `RUNS/full-1`, ...; seed S of one set is paired with
seed S of the other. For each instruction the difference B - A (correct or not; target distance)
is averaged over the seeds, and its 95% interval comes from `metrics.bootstrap_moves`: the moves
are resampled (2000 times, seed 0), the 9 instructions of a move together; a second interval
resamples whole scenes (the moves of a world together), the honest one for a claim about new
worlds. This is the protocol of docs/best.md. Scores are cached in each run folder
(`tables.run_errors`).

With `--folds K` the runs are the scene-grouped k-fold inside train (`train.folds=K`), named
`PREFIX-foldF-S`; each is scored on its held-out fold (`--split heldout`) and the folds are put
together, so every train instruction is scored once per seed by a model that never saw its scene.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

import numpy as np

from blockmover.data import Vocab, load_split, make_batch, split_folds
from blockmover.errors import BlockmoverError
from blockmover.features import gold_references
from blockmover.metrics import bootstrap_moves, summarize
from blockmover.tables import Scored, mean_std, run_errors


def seeds_of(text: str) -> list[int]:
    low, _, high = text.partition("-")
    return list(range(int(low), int(high or low) + 1))


def concatenated(folds: list[Scored]) -> Scored:
    """The k runs of one seed, each on its held-out fold, as one scoring of all of train."""
    errors = {k: np.concatenate([f.errors[k] for f in folds]) for k in folds[0].errors}
    moves = [m for f in folds for m in f.moves]
    return Scored(summarize(errors), errors, moves)


def touches_a_block(split: str, folds: int) -> np.ndarray:
    """(E,) whether each instruction's target touches a block (it has a gold reference,
    `features.gold_references`), in the order the runs are scored in."""
    train = load_split("train")
    parts = (
        [split_folds(train, folds, f)[1] for f in range(folds)] if folds else [load_split(split)]
    )
    examples = [ex for part in parts for ex in part]
    batch = make_batch(examples, Vocab([]))
    gold = gold_references(batch.world, batch.target, batch.source, batch.block_mask)  # (E, N)
    return gold.any(-1).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="the baseline runs' prefix, e.g. runs/full")
    parser.add_argument("b", help="the candidate runs' prefix, e.g. runs/best")
    parser.add_argument("--split", default="dev")
    parser.add_argument("--seeds", default="0-4", help="a range, e.g. 0-4")
    parser.add_argument("--folds", type=int, default=0, help="k-fold runs PREFIX-foldF-S")
    args = parser.parse_args()
    seeds = seeds_of(args.seeds)
    if args.folds:
        args.split = "heldout"
        scored = {
            side: [
                concatenated(
                    [run_errors(f"{prefix}-fold{f}-{s}", "heldout") for f in range(args.folds)]
                )
                for s in seeds
            ]
            for side, prefix in (("a", args.a), ("b", args.b))
        }
    else:
        scored = {
            side: [run_errors(f"{prefix}-{s}", args.split) for s in seeds]
            for side, prefix in (("a", args.a), ("b", args.b))
        }
    moves = scored["a"][0].moves
    assert all(r.moves == moves for side in scored.values() for r in side), "splits differ"
    report: dict = {"split": args.split, "seeds": seeds, "folds": args.folds}
    for side, prefix in (("a", args.a), ("b", args.b)):
        per_seed = [r.metrics for r in scored[side]]
        report[prefix] = {
            m: mean_std([x[m] for x in per_seed]) for m in ("source_acc", "target_mean")
        } | {"per_seed": [[x["source_acc"], x["target_mean"]] for x in per_seed]}
    difference = {
        key: np.mean(
            [
                b.errors[key].astype(float) - a.errors[key].astype(float)
                for a, b in zip(*scored.values(), strict=True)
            ],
            axis=0,
        )  # (E,) seed-averaged per-instruction difference, B - A
        for key in ("source_correct", "target_error")
    }
    intervals = bootstrap_moves(difference, moves, resamples=2000)
    by_scene = bootstrap_moves(difference, [scene for scene, _ in moves], resamples=2000)
    report["b_minus_a"] = {
        metric: [float(difference[key].mean()), intervals[metric]]
        for metric, key in (("source_acc", "source_correct"), ("target_mean", "target_error"))
    }
    report["b_minus_a_scene_interval"] = {m: by_scene[m] for m in ("source_acc", "target_mean")}
    touches = touches_a_block(args.split, args.folds)
    report["target_mean_by_reference"] = {
        prefix: {
            "touches_a_block": float(np.mean([r.errors["target_error"][touches] for r in side])),
            "touches_none": float(np.mean([r.errors["target_error"][~touches] for r in side])),
            "share_touching": float(touches.mean()),
        }
        for prefix, side in zip((args.a, args.b), scored.values(), strict=True)
    }
    print(json.dumps(report, indent=1))


def run(script_main: Callable[[], None]) -> None:
    """A comparison script's entry point: a missing or damaged run folder exits with its
    message, not a traceback (compare_probes.py shares it)."""
    try:
        script_main()
    except BlockmoverError as err:
        raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    run(main)
