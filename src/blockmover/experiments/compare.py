"""Seed-paired comparisons of two sets of runs (`blockmover compare A B`).

`RUNS/full` names the runs `RUNS/full-0`, `RUNS/full-1`, ...; seed S of one set is paired with
seed S of the other. For each instruction (or probe) the difference B - A (correct or not;
target distance in block lengths) is averaged over the seeds, and its 95% intervals come from
`metrics.bootstrap_moves`, the one bootstrap every interval uses (2000 resamples, seed 0): one
resamples moves (the 9 instructions of a move together; on a probe file, a start state's
probes), the other whole scenes (the moves of a world together), the honest one for a claim
about new worlds.

With `folds=K` the runs are the scene-grouped k-fold inside train (`train.folds=K`), named
`PREFIX-foldF-S`; each is scored on its held-out fold (`--split heldout`) and the folds are put
together, so every train instruction is scored once per seed by a model that never saw its scene.
Scores are cached in each run folder (`tables.run_errors`). The protocol is docs/protocol.md.

A side may be an ensemble (`members`): the runs of those seeds read as one model
(`evaluate.load_runs`: probabilities averaged, the targets' mean), on the k-fold one ensemble a
fold. It is one model, not one a seed, so every seed of the other side is paired with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from blockmover.checkpoint import read_metrics
from blockmover.data import Vocab, load_split, make_batch, split_folds
from blockmover.experiments.tables import Scored, mean_std, run_errors, scored_result
from blockmover.features import gold_references
from blockmover.metrics import bootstrap_moves, summarize
from blockmover.probes import SHIPPED, Probe, probe_errors, read_probes

KEYS = (("source_acc", "source_correct"), ("target_mean", "target_error"))
"""Each reported metric and the per-example error it averages."""
RESAMPLES = 2000
REPORT_KEYS = {"split", "seeds", "folds", "file", "probes", "b_minus_a", "b_minus_a_scene_interval"}
REPORT_KEYS |= {"target_mean_by_reference", "dataset", "members"}
"""A report's keys other than the two sides' (which are named by their prefixes)."""


def concatenated(folds: list[Scored]) -> Scored:
    """The k runs of one seed, each on its held-out fold, as one scoring of all of train."""
    errors = {k: np.concatenate([f.errors[k] for f in folds]) for k in folds[0].errors}
    moves = [m for f in folds for m in f.moves]
    return Scored(summarize(errors), errors, moves)


def touches_a_block(
    split: str, folds: int, data_dir: str | Path | None = None, dataset: str = "blank"
) -> np.ndarray:
    """(E,) whether each instruction's target touches a block (it has a gold reference,
    `features.gold_references`), in the order the runs are scored in."""
    parts = (
        [split_folds(load_split("train", data_dir), folds, f)[1] for f in range(folds)]
        if folds
        else [load_split(split, data_dir, dataset)]
    )
    examples = [ex for part in parts for ex in part]
    batch = make_batch(examples, Vocab([]))
    gold = gold_references(batch.world, batch.target, batch.source, batch.block_mask)  # (E, N)
    return gold.any(-1).numpy()


def paired_difference(
    a: Sequence[dict[str, np.ndarray]], b: Sequence[dict[str, np.ndarray]]
) -> dict[str, np.ndarray]:
    """(E,) per example, the seed-averaged difference B - A of each error in `KEYS`; seed i of
    `a` is paired with seed i of `b`, and a side of one model (an ensemble) with every seed of
    the other."""
    a = list(a) * len(b) if len(a) == 1 else a
    b = list(b) * len(a) if len(b) == 1 else b
    return {
        key: np.mean(
            [y[key].astype(float) - x[key].astype(float) for x, y in zip(a, b, strict=True)],
            axis=0,
        )
        for _, key in KEYS
    }


Members = tuple[Sequence[int] | None, Sequence[int] | None]
"""A's and B's ensemble seeds; None: the side is one model a seed."""


def models_of(seeds: Sequence[int], members: Sequence[int] | None) -> list[list[int]]:
    """The models a side scores, each as the seeds of its runs: one run a seed, or the one
    ensemble of the `members`' runs."""
    return [list(members)] if members else [[s] for s in seeds]


def model_errors(
    runs: list[str],
    split: str,
    data_dir: str | Path | None = None,
    dataset: str = "blank",
    readout: str | None = None,
    mirror_average: str | None = None,
) -> Scored:
    """One model's errors on a split: one run's (`tables.run_errors`, cached in its folder) or
    several runs' as one model, their ensemble (not cached: it has no folder of its own)."""
    if len(runs) == 1:
        return run_errors(
            runs[0],
            split,
            data_dir,
            dataset=dataset,
            readout=readout,
            mirror_average=mirror_average,
        )
    from blockmover.evaluate import evaluate_members, load_runs

    members = load_runs(runs, mirror_average=mirror_average)
    return scored_result(
        evaluate_members(members, split, data_dir, dataset=dataset, readout=readout)
    )


def compare_runs(
    a: str,
    b: str,
    split: str = "dev",
    seeds: Sequence[int] = (0, 1, 2, 3, 4),
    folds: int = 0,
    data_dir: str | Path | None = None,
    dataset: str = "blank",
    readouts: tuple[str | None, str | None] = (None, None),
    mirror_averages: tuple[str | None, str | None] = (None, None),
    members: Members = (None, None),
) -> dict[str, Any]:
    """Runs `A-S` against `B-S` on `split` of `dataset` (with `folds`, `A-foldF-S` on their
    held-out folds of blank train):
    each side's mean ± std over seeds, B - A with intervals over moves (`b_minus_a`) and over
    scenes (`b_minus_a_scene_interval`), and the target mean split by whether the target
    touches a block. `readouts` reads A's and B's targets by a read-out other than their runs'
    own (None: the run's own), and `mirror_averages` reads each side's worlds so
    (`model.mirror_average`), so that one run read two ways is a pair of arms; a side read so
    is named `PREFIX (READOUT, mirror CHOICE)` in the report (`side_name`). `members` makes a
    side one ensemble of those seeds' runs (on the k-fold, one a fold)."""
    seeds = list(seeds)
    sides = (
        ("a", a, readouts[0], mirror_averages[0], members[0]),
        ("b", b, readouts[1], mirror_averages[1], members[1]),
    )
    if folds:
        split = "heldout"
        scored = {
            side: [
                concatenated(
                    [
                        model_errors(
                            [f"{prefix}-fold{f}-{s}" for s in model],
                            "heldout",
                            data_dir,
                            readout=readout,
                            mirror_average=mirror,
                        )
                        for f in range(folds)
                    ]
                )
                for model in models_of(seeds, ensemble)
            ]
            for side, prefix, readout, mirror, ensemble in sides
        }
    else:
        scored = {
            side: [
                model_errors(
                    [f"{prefix}-{s}" for s in model], split, data_dir, dataset, readout, mirror
                )
                for model in models_of(seeds, ensemble)
            ]
            for side, prefix, readout, mirror, ensemble in sides
        }
    a, b = (side_name(p, readout, mirror, ensemble) for _, p, readout, mirror, ensemble in sides)
    moves = scored["a"][0].moves
    if not all(r.moves == moves for side in scored.values() for r in side):
        raise ValueError("the runs were scored on different examples")
    report: dict[str, Any] = {"split": split, "seeds": seeds, "folds": folds}
    if dataset != "blank":
        report["dataset"] = dataset
    if any(members):
        report["members"] = [list(m) if m else None for m in members]
    for side, prefix in (("a", a), ("b", b)):
        per_seed = [r.metrics for r in scored[side]]
        report[prefix] = {m: mean_std([x[m] for x in per_seed]) for m, _ in KEYS} | {
            "per_seed": [[x["source_acc"], x["target_mean"]] for x in per_seed]
        }
    difference = paired_difference([r.errors for r in scored["a"]], [r.errors for r in scored["b"]])
    intervals = bootstrap_moves(difference, moves, resamples=RESAMPLES)
    by_scene = bootstrap_moves(difference, [scene for scene, _ in moves], resamples=RESAMPLES)
    report["b_minus_a"] = {
        metric: [float(difference[key].mean()), intervals[metric]] for metric, key in KEYS
    }
    report["b_minus_a_scene_interval"] = {m: by_scene[m] for m, _ in KEYS}
    touches = touches_a_block(split, folds, data_dir, dataset)
    report["target_mean_by_reference"] = {
        prefix: {
            "touches_a_block": float(np.mean([r.errors["target_error"][touches] for r in side])),
            "touches_none": float(np.mean([r.errors["target_error"][~touches] for r in side])),
            "share_touching": float(touches.mean()),
        }
        for prefix, side in zip((a, b), scored.values(), strict=True)
    }
    return report


def side_name(
    prefix: str,
    readout: str | None = None,
    mirror_average: str | None = None,
    members: Sequence[int] | None = None,
) -> str:
    """A side's name in a report: its prefix, with which seeds make it one model and how it was
    read when not as its runs were."""
    asked = [f"seeds {','.join(map(str, members))} as one" if members else ""]
    asked += [readout or "", f"mirror {mirror_average}" if mirror_average else ""]
    return f"{prefix} ({', '.join(a for a in asked if a)})" if any(asked) else prefix


def probe_errors_of(
    run: str | list[str], probes: list[Probe], mirror_average: str | None = None
) -> dict[str, np.ndarray]:
    """(P,) source correct and target distance (block lengths) of one run (or several as one
    model) on `probes`, each world read as `mirror_average` says (None: as the run reads it)."""
    from blockmover.api import load

    runs: str | list[str | Path] = run if isinstance(run, str) else list(run)
    source, dist = probe_errors(probes, load(runs, mirror_average=mirror_average).predict_many)
    return {"source_correct": source, "target_error": dist}


def compare_probes(
    a: str,
    b: str,
    seeds: Sequence[int] = (0, 1, 2, 3, 4),
    folds: int = 0,
    file: str | Path = SHIPPED,
    data_dir: str | Path | None = None,
    mirror_averages: tuple[str | None, str | None] = (None, None),
    members: Members = (None, None),
) -> dict[str, Any]:
    """Runs `A-S` against `B-S` on a probe file. Without `folds` each run answers the probes of
    dev worlds; with `folds=K` run `A-foldF-S` answers the probes of the train scenes its fold
    held out (`data.split_folds`), so every train-world probe is answered by a model that never
    saw its world (nor, then, templated sentences in it). `b_minus_a` holds each metric's B - A,
    its interval over start states and its interval over scenes. `mirror_averages` and
    `members` make A's and B's sides as `compare_runs` does."""
    seeds = list(seeds)
    probes = read_probes(Path(file))
    if folds:  # fold f's runs answer the probes of the train scenes fold f held out
        train = load_split("train", data_dir)
        held = [{ex.scene for ex in split_folds(train, folds, f)[1]} for f in range(folds)]
        parts = [[p for p in probes if p.split == "train" and p.scene in h] for h in held]
        where = [f"-fold{f}" for f in range(folds)]
    else:
        parts = [[p for p in probes if p.split == "dev"]]
        where = [""]
    ordered = [p for part in parts for p in part]
    sides = ((a, mirror_averages[0], members[0]), (b, mirror_averages[1], members[1]))
    a, b = (side_name(prefix, None, mirror, ensemble) for prefix, mirror, ensemble in sides)

    def answered(prefix: str, mirror: str | None, model: list[int]) -> dict[str, np.ndarray]:
        """One model of a side on every part, each fold's runs asked once: (P,) per key."""
        answers = []
        for w, part in zip(where, parts, strict=True):
            runs = [f"{prefix}{w}-{s}" for s in model]
            answers.append(probe_errors_of(runs if len(runs) > 1 else runs[0], part, mirror))
        return {key: np.concatenate([r[key] for r in answers]) for _, key in KEYS}

    scored = {
        name: [answered(prefix, mirror, model) for model in models_of(seeds, ensemble)]
        for name, (prefix, mirror, ensemble) in zip((a, b), sides, strict=True)
    }
    report: dict[str, Any] = {"file": str(file), "probes": len(ordered), "seeds": seeds}
    if any(members):
        report["members"] = [list(m) if m else None for m in members]
    for prefix, runs in scored.items():
        report[prefix] = {m: mean_std([float(r[key].mean()) for r in runs]) for m, key in KEYS}
    difference = paired_difference(scored[a], scored[b])  # (P,) seed-averaged B - A
    worlds = bootstrap_moves(difference, [(p.scene, p.start) for p in ordered], RESAMPLES)
    scenes = bootstrap_moves(difference, [p.scene for p in ordered], resamples=RESAMPLES)
    report["b_minus_a"] = {
        metric: [float(difference[key].mean()), worlds[metric], scenes[metric]]
        for metric, key in KEYS
    }
    return report


def fold_sizes(folds: int, data_dir: str | Path | None = None) -> list[int]:
    """The instruction count of each held-out fold of train."""
    train = load_split("train", data_dir)
    return [len(split_folds(train, folds, f)[1]) for f in range(folds)]


def fold_curves(
    prefixes: Sequence[str], folds: int = 4, seed: int = 0, data_dir: str | Path | None = None
) -> dict[str, Any]:
    """Held-out learning curves of k-fold runs, from their metrics logs alone.

    For each prefix, the runs `PREFIX-foldF-S` are read and, per epoch, the held-out source
    accuracy and target mean are averaged over the folds, weighted by each fold's instruction
    count (their `dev_*` columns: a k-fold run's "dev" is its held-out fold). `selected` is
    the epochs the selection score picked (optimistic: chosen on the fold it is scored on),
    `last` the last epoch (no choice made)."""
    weights = np.array(fold_sizes(folds, data_dir), dtype=float)
    weights /= weights.sum()
    report = {}
    for prefix in prefixes:
        logs = [read_metrics(Path(f"{prefix}-fold{f}-{seed}")) for f in range(folds)]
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
                float(weights @ acc[np.arange(folds), chosen]),
                float(weights @ tgt[np.arange(folds), chosen]),
            ],
            "last": [float(weights @ acc[:, -1]), float(weights @ tgt[:, -1])],
        }
    return report


def _interval(values: Sequence[float], scale: float, digits: int) -> str:
    low, high = (v * scale for v in values)
    return f"[{low:+.{digits}f}, {high:+.{digits}f}]"


def summary(report: dict[str, Any]) -> list[str]:
    """A `compare_runs` or `compare_probes` report as readable lines: each side's mean ± std
    over seeds, then B - A with its intervals (source accuracy in points)."""
    sides = [k for k in report if k not in REPORT_KEYS]  # the two prefixes
    where = (
        f"probes of {report['file']} ({report['probes']})"
        if "file" in report
        else ("labeled " if report.get("dataset") == "labeled" else "")
        + f"{report['split']}"
        + (f", {report['folds']} folds" if report["folds"] else "")
    )
    lines = [f"{where}; seeds {', '.join(map(str, report['seeds']))}"]
    for side in sides:
        (acc, acc_std), (tgt, tgt_std) = report[side]["source_acc"], report[side]["target_mean"]
        spread = f" ± {100 * acc_std:.1f}" if acc_std is not None else ""
        tspread = f" ± {tgt_std:.2f}" if tgt_std is not None else ""
        lines.append(
            f"  {side}: source acc {100 * acc:.1f}{spread}%, target mean {tgt:.2f}{tspread}"
        )
    units = ("start states", "scenes") if "file" in report else ("moves", "scenes")
    diff = report["b_minus_a"]
    for metric, scale, digits, unit in (
        ("source_acc", 100, 1, "points"),
        ("target_mean", 1, 2, "blocks"),
    ):
        value, first = diff[metric][0], diff[metric][1]
        second = diff[metric][2] if "file" in report else report["b_minus_a_scene_interval"][metric]
        lines.append(
            f"  B - A {metric}: {value * scale:+.{digits}f} {unit}, 95% over {units[0]} "
            f"{_interval(first, scale, digits)}, over {units[1]} {_interval(second, scale, digits)}"
        )
    return lines
