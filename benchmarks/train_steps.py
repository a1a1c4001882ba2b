"""Seconds of a config's first training steps: one epoch cut short, timed inside `train`.

    python benchmarks/train_steps.py [--config best] [--steps 120] [--set KEY=VALUE ...]

For comparing ways of running a step on this machine's cores (docs/speed.md, "Where a `best`
epoch goes"): one process at two threads against one thread (`--set train.threads=1`), or two
processes side by side, each at one thread on half a batch (`--set train.threads=1 --set
train.batch_size=16`, started twice at once). The steps are the training loop's own
(`train._train_epoch`, its batches cut after `--steps`), so they include the batch's noise,
the forward and backward passes, the clipping and Adam; the epoch's dev pass is not timed.
Each start state gets 2 + 1 templated sentences (`--set` may give others): building the shipped
config's 16 + 8 takes longer than the steps, and a step's work is the same kind. Two epochs
run and both are reported (the second with warm caches). Prints one JSON object. Not a test.
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
import time
from typing import Any

import blockmover.train as training
from blockmover.config import load_config

FEW_TEMPLATED = ["train.synthetic=2", "train.synthetic_counted=1"]


def timed_steps(config: str, steps: int, overrides: list[str]) -> list[float]:
    """Wall seconds of each of two epochs of `steps` training steps."""
    cfg = load_config(config, [*FEW_TEMPLATED, *overrides, "train.epochs=2"])
    batches, epoch = training.length_bucketed_batches, training._train_epoch
    seconds: list[float] = []

    def first_batches(*args: Any, **kwargs: Any) -> Any:
        return itertools.islice(batches(*args, **kwargs), steps)

    def timed_epoch(*args: Any, **kwargs: Any) -> dict[str, float]:
        began = time.perf_counter()
        losses = epoch(*args, **kwargs)
        seconds.append(time.perf_counter() - began)
        return losses

    training.length_bucketed_batches = first_batches
    training._train_epoch = timed_epoch
    try:
        with tempfile.TemporaryDirectory() as out:
            training.train(cfg, out, progress=False)
    finally:
        training.length_bucketed_batches = batches
        training._train_epoch = epoch
    return seconds


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="best")
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="a config override"
    )
    args = parser.parse_args(argv)
    seconds = timed_steps(args.config, args.steps, args.overrides)
    report = {
        "config": args.config,
        "overrides": args.overrides,
        "steps": args.steps,
        "epoch_seconds": [round(s, 3) for s in seconds],
    }
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
