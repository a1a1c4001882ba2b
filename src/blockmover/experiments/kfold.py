"""Train arms on the scene-grouped k-fold inside train, on Ray (`blockmover kfold`).

An arm is `NAME=CONFIG` with optional `:key=value,key=value` settings. Every arm trains its
`NAME-foldF-S` runs (fold F of `train.folds`, seed S) through `runner.train_runs`, which skips
finished runs and resumes unfinished ones, so the command can be stopped and run again. Each
run holds out its fold's train scenes for scoring and selection; dev and test are not read.
`blockmover compare RUNS/A RUNS/B --folds K` then judges two arms (`experiments.compare`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rich.console import Console

from blockmover.errors import InputError
from blockmover.experiments.runner import TrainReport, plan_fold_runs, train_runs


def seeds_of(text: str, option: str = "--seeds") -> list[int]:
    """A seed or an inclusive range, `0` or `0-4`, as the seeds it names (`option` is the flag
    an error names)."""
    low, _, high = text.partition("-")
    try:
        seeds = list(range(int(low), int(high or low) + 1))
    except ValueError:
        raise InputError(f"{option} takes a seed or a range such as 0-4, not {text!r}") from None
    if not seeds:
        raise InputError(f"{option} {text!r} names no seed; give LOW-HIGH with LOW <= HIGH")
    return seeds


def parse_arm(text: str) -> tuple[str, tuple[str, list[str]]]:
    """`NAME=CONFIG[:k=v,k=v]` -> (NAME, (CONFIG, [k=v, ...]))."""
    name, sep, rest = text.partition("=")
    if not sep or not name or not rest:
        raise InputError(f"--arm takes NAME=CONFIG[:key=value,...], not {text!r}")
    config, _, settings = rest.partition(":")
    return name, (config, [item for item in settings.split(",") if item])


def kfold(
    runs: str | Path,
    arms: Sequence[str],
    folds: int = 4,
    seeds: Sequence[int] = (0,),
    jobs: int | None = None,
    address: str | None = None,
    overrides: Sequence[str] = (),
    data_dir: str | Path | None = None,
    device: str = "cpu",
    console: Console | None = None,
) -> TrainReport:
    """Train every arm's `RUNS/NAME-foldF-S` run (each `--arm` text as `parse_arm` reads it);
    `overrides` apply to every run, after each arm's own settings."""
    parsed = dict(parse_arm(text) for text in arms)
    specs = plan_fold_runs(parsed, folds, list(seeds), runs, list(overrides))
    return train_runs(
        specs,
        jobs,
        data_dir=data_dir,
        device=device,
        overrides=list(overrides),
        console=console,
        address=address,
    )
