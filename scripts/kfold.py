"""Train arms on the scene-grouped k-fold inside train, on Ray (a local one by default).

    python scripts/kfold.py --runs KFOLD --arm lh=last-hidden \\
        --arm lh-paper=last-hidden:model.last_hidden_context=paper [--folds 4] [--seeds 0-1]
    python scripts/compare_runs.py KFOLD/lh KFOLD/lh-paper --folds 4 --seeds 0-1

An arm is `NAME=CONFIG` with optional `:key=value,key=value` settings. Every arm trains its
`NAME-foldF-S` runs (fold F of `train.folds`, seed S) through `runner.train_runs`, which skips
finished runs and resumes unfinished ones, so the command can be stopped and run again. Each
run holds out its fold's train scenes for scoring and selection; dev and test are not read.
"""

from __future__ import annotations

import argparse
import sys

from compare_runs import seeds_of  # the same seed ranges as the comparison reads
from rich.console import Console

from blockmover.runner import plan_fold_runs, train_runs


def parse_arm(text: str) -> tuple[str, tuple[str, list[str]]]:
    """`NAME=CONFIG[:k=v,k=v]` -> (NAME, (CONFIG, [k=v, ...]))."""
    name, sep, rest = text.partition("=")
    if not sep or not name or not rest:
        raise SystemExit(f"--arm takes NAME=CONFIG[:key=value,...], not {text!r}")
    config, _, settings = rest.partition(":")
    return name, (config, [item for item in settings.split(",") if item])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", required=True, help="folder of the k-fold run folders")
    parser.add_argument("--arm", action="append", required=True, help="NAME=CONFIG[:k=v,...]")
    parser.add_argument("--folds", type=int, default=4, help="train.folds (default 4)")
    parser.add_argument("--seeds", default="0", help="a seed or a range, e.g. 0-2 (default 0)")
    parser.add_argument("--jobs", type=int, default=None, help="runs at once (default: CPUs)")
    parser.add_argument("--address", default=None, help="join a Ray cluster (auto|HOST:PORT)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="k=v")
    args = parser.parse_args()
    arms = dict(parse_arm(text) for text in args.arm)
    specs = plan_fold_runs(arms, args.folds, seeds_of(args.seeds), args.runs, args.overrides)
    report = train_runs(specs, args.jobs, overrides=args.overrides, address=args.address)
    console = Console(stderr=True)
    console.print(
        f"{len(report.trained)} trained, {len(report.reused)} already done, "
        f"{len(report.failed)} failed, in {report.seconds:.0f} s"
    )
    sys.exit(1 if report.failed else 0)


if __name__ == "__main__":
    main()
