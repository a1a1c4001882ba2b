"""Tan & Bansal (2018) Tables 1 (dev) and 2 (test) from finished run folders, beside `paper.py`.

Reads only run folders (and the data, to score a run once): nothing here trains. Each run's
per-example errors on a split are cached in its folder as `eval-{split}.json` (recomputed when
`best.safetensors` is newer). Single-model rows are the mean ± sample std (ddof=1) over seeds,
ensemble rows (section "Final Test Results", 8-model ensembles) the ensemble's own number, each
with the paper's number beside it; the headline rows of Table 2 get a 95% bootstrap interval over
moves (`metrics.bootstrap_moves`). `results.json` holds every number, and per run its own value,
so a new statistic over the seeds needs no retraining.

Ours, not the paper's: how an ensemble joins its members' targets (mean or elementwise median)
is chosen per ensemble row by the lower dev target mean, then applied to test; the tables say
which. The paper does not say how its ensembles combine targets.
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from blockmover.checkpoint import BEST, EVAL_CACHE, write_text
from blockmover.constants import METRIC_COLUMNS, format_metric
from blockmover.experiments.paper import TABLES, Row
from blockmover.metrics import bootstrap_moves

UNITS = {m: "fraction" if m.endswith("_acc") else "block lengths" for m in METRIC_COLUMNS}
EVAL_FORMAT = 1  # bump when eval-{split}.json changes shape
STD_KIND = "sample standard deviation (ddof=1)"


class Run(NamedTuple):
    """A finished run folder of a table config."""

    config: str
    seed: int
    folder: Path

    @property
    def name(self) -> str:
        return self.folder.name


@dataclass
class Scored:
    """One run's (or ensemble's) errors on a split, with each example's move."""

    metrics: dict[str, float]
    errors: dict[str, np.ndarray]
    moves: list[tuple[str, int]]  # (scene, start) per example


def scored_result(result: Any) -> Scored:
    """A `SplitResult` as its metrics, per-example errors and moves."""
    moves = [(ex.scene, ex.start) for ex in result.examples]
    return Scored(dict(result.metrics), result.errors, moves)


def run_errors(
    folder: str | Path,
    split: str,
    data_dir: str | Path | None = None,
    device: str = "cpu",
    dataset: str = "blank",
    readout: str | None = None,
    mirror_average: str | None = None,
) -> Scored:
    """A run's per-example errors on a split of `dataset`, from `eval-{split}.json` (labeled:
    `eval-labeled-{split}.json`; a `readout` other than the run's own: `eval-{split}-{readout}.json`;
    a `mirror_average` other than the run's own: `eval-{split}[-{readout}]-mirror-{choice}.json`)
    when it is newer than `best.safetensors`, else computed and cached there."""
    from blockmover.evaluate import evaluate_members, load_runs

    folder = Path(folder)
    name = f"{EVAL_CACHE}{split}" if dataset == "blank" else f"{EVAL_CACHE}{dataset}-{split}"
    name += f"-{readout}" if readout else ""
    cache = folder / (f"{name}-mirror-{mirror_average}.json" if mirror_average else f"{name}.json")
    if cache.exists() and cache.stat().st_mtime >= (folder / BEST).stat().st_mtime:
        saved = json.loads(cache.read_text())
        if saved.get("format") == EVAL_FORMAT:
            return Scored(
                saved["metrics"],
                {k: np.asarray(v) for k, v in saved["errors"].items()},
                [(m[0], int(m[1])) for m in saved["examples"]],
            )
    members = load_runs([folder], device, mirror_average=mirror_average)
    result = evaluate_members(members, split, data_dir, dataset=dataset, readout=readout)
    examples = [[ex.scene, ex.start, ex.note] for ex in result.examples]
    errors = {k: v.tolist() for k, v in result.errors.items()}
    write_text(
        cache,
        json.dumps(
            {"format": EVAL_FORMAT, "split": split, "metrics": result.metrics}
            | {"examples": examples, "errors": errors}
        ),
    )
    return scored_result(result)


class Scorer:
    """Scores runs and ensembles once each, for both tables."""

    def __init__(self, data_dir: str | Path | None = None, device: str = "cpu") -> None:
        self.data_dir, self.device = data_dir, device
        self.singles: dict[tuple[Path, str], Scored] = {}
        self.ensembles: dict[tuple[tuple[Path, ...], str, str], Scored] = {}

    def single(self, run: Run, split: str) -> Scored:
        key = (run.folder, split)
        if key not in self.singles:
            self.singles[key] = run_errors(run.folder, split, self.data_dir, self.device)
        return self.singles[key]

    def ensemble(self, runs: Sequence[Run], split: str, combine: str) -> Scored:
        key = (tuple(r.folder for r in runs), split, combine)
        if key not in self.ensembles:
            from blockmover.evaluate import evaluate_members, load_runs

            members = load_runs([r.folder for r in runs], self.device)
            result = evaluate_members(members, split, self.data_dir, combine=combine)
            self.ensembles[key] = scored_result(result)
        return self.ensembles[key]

    def best_combine(self, runs: Sequence[Run]) -> str:
        """The target combination with the lower dev target mean (ties: mean)."""
        from blockmover.predict import COMBINES

        scores = {c: self.ensemble(runs, "dev", c).metrics["target_mean"] for c in COMBINES}
        return min(scores, key=lambda c: (scores[c], c != "mean"))

    def floors(self, split: str) -> dict[str, dict[str, float]]:
        from blockmover.experiments.floors import floor_metrics

        return floor_metrics(split, self.data_dir)


@dataclass
class RowResult:
    """One row's numbers: per metric a value (mean over seeds, or the ensemble's), a std or
    None, an interval or None; which runs made it, each run's own values, and the paper's row."""

    row: Row
    split: str
    values: dict[str, float | None]
    std: dict[str, float | None]
    runs: list[str] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    per_run: dict[str, dict[str, float]] | None = None  # metric -> {run name: value}
    ci95: dict[str, tuple[float, float]] = field(default_factory=dict)
    ci_of: str | None = None  # the run (or "ensemble") the interval is computed on
    combine: str | None = None  # ensembles: how targets were joined


def mean_std(values: Sequence[float]) -> tuple[float, float | None]:
    """Mean and sample standard deviation (ddof=1; None for a single value)."""
    mean = float(np.mean(values))
    return mean, (float(np.std(values, ddof=1)) if len(values) > 1 else None)


def cell(metric: str, value: float | None, std: float | None = None) -> str:
    """`constants.format_metric`, with `–` for a number that is missing."""
    if value is None or math.isnan(value):
        return "–"
    return format_metric(metric, value, std)


def format_interval(metric: str, interval: tuple[float, float] | None) -> str:
    if interval is None:
        return ""
    lo, hi = interval
    if metric.endswith("_acc"):
        return f"[{100 * lo:.1f}, {100 * hi:.1f}]%"
    return f"[{lo:.2f}, {hi:.2f}]"


def _intervals(scored: Scored, columns: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    return {m: v for m, v in bootstrap_moves(scored.errors, scored.moves).items() if m in columns}


def score_row(
    row: Row, split: str, done: Mapping[str, Sequence[Run]], scorer: Scorer
) -> RowResult | None:
    """A row's numbers, or None when one of its configs has no finished run (or an ensemble
    has fewer than 2 members)."""
    if not all(done.get(c) for c in row.configs):
        return None
    runs = [r for c in row.configs for r in done[c]]
    if row.ensemble and len(runs) < 2:
        return None
    names, seeds = [r.name for r in runs], sorted({r.seed for r in runs})
    if row.ensemble:
        combine = row.combine or scorer.best_combine(runs)
        scored = scorer.ensemble(runs, split, combine)
        values: dict[str, float | None] = {m: scored.metrics[m] for m in row.columns}
        result = RowResult(row, split, values, dict.fromkeys(row.columns), names, seeds)
        result.combine = combine
        if row.headline:
            result.ci95, result.ci_of = _intervals(scored, row.columns), "ensemble"
        return result
    per_run = {r.name: scorer.single(r, split).metrics for r in runs}
    means: dict[str, float | None] = {}
    std: dict[str, float | None] = {}
    for m in row.columns:
        means[m], std[m] = mean_std([metrics[m] for metrics in per_run.values()])
    by_metric = {m: {name: metrics[m] for name, metrics in per_run.items()} for m in row.columns}
    result = RowResult(row, split, means, std, names, seeds, by_metric)
    if row.headline:
        first = runs[0]  # seed 0 when it is there (runs are in seed order)
        result.ci95, result.ci_of = _intervals(scorer.single(first, split), row.columns), first.name
    return result


def floor_row(row: Row, split: str, floors: Mapping[str, Mapping[str, float]]) -> RowResult:
    """A floor's row (`blockmover.floors`): every column, missing ones as None."""
    metrics = floors.get(row.key, {})
    values = {m: None if metrics.get(m) is None else float(metrics[m]) for m in METRIC_COLUMNS}
    return RowResult(row, split, values, dict.fromkeys(METRIC_COLUMNS))


def _machine() -> str:
    import torch

    cpu = platform.processor() or platform.machine()
    return (
        f"{platform.platform()}, {os.cpu_count()} CPUs ({cpu}), Python "
        f"{platform.python_version()}, torch {torch.__version__}"
    )


def caption(
    table: int, split: str, rows: list[RowResult], seeds: int, wall: str, scored: Scored | None
) -> str:
    """The line above a table: what its numbers are, and where they were made."""
    size = f"{len(scored.moves)} instructions in {len(set(scored.moves))} moves" if scored else ""
    combines = [f"{r.row.label}: {r.combine}" for r in rows if r.combine is not None]
    parts = [
        f"**Table {table}: {split} split** ({size}). Source accuracy in %, distances in block "
        "lengths (lower is better).",
        f"Single-model rows: mean ± {STD_KIND} over seeds 0–{seeds - 1} "
        "(column n: runs found); ensemble rows: the ensemble's own number.",
        "Each row's next line (*paper*) is Tan & Bansal (2018)'s number.",
    ]
    if any(r.ci95 for r in rows):
        parts.append(
            "*95% CI*: percentile bootstrap over moves (1000 resamples of the moves, seed 0), on "
            "the seed-0 run for single-model rows and on the ensemble for ensemble rows."
        )
    if combines:
        parts.append(
            "Ensembles average source probabilities; their targets are the members' mean or "
            "elementwise median, whichever has the lower dev target mean (chosen on dev, applied "
            f"to test): {'; '.join(combines)}."
        )
    parts.append(f"Machine: {_machine()}. {wall}")
    return " ".join(parts)


def markdown_table(rows: list[RowResult], caption: str) -> str:
    """The rows as a markdown table under a caption line."""
    titles = " | ".join(
        m.replace("_acc", " accuracy").replace("_", " ").capitalize() for m in METRIC_COLUMNS
    )
    lines = [caption, "", f"| Model | n | {titles} |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [
            cell(m, r.values.get(m), r.std.get(m)) if m in r.values else "" for m in METRIC_COLUMNS
        ]
        n = str(len(r.runs)) if r.runs else ""
        lines.append(f"| {r.row.label} | {n} | " + " | ".join(cells) + " |")
        if any(r.row.paper.get(m) is not None for m in r.row.columns):
            paper = [
                cell(m, r.row.paper.get(m)) if m in r.row.columns else "" for m in METRIC_COLUMNS
            ]
            lines.append("| *paper* | | " + " | ".join(paper) + " |")
        if r.ci95:
            ci = [format_interval(m, r.ci95.get(m)) for m in METRIC_COLUMNS]
            of = "ensemble" if r.ci_of == "ensemble" else f"{r.ci_of} run"
            lines.append(f"| *95% CI ({of})* | | " + " | ".join(ci) + " |")
    return "\n".join(lines) + "\n"


def result_records(rows: list[RowResult], table: int) -> list[dict[str, Any]]:
    """Every number of a table as one flat record."""
    records = []
    for r in rows:
        for m in r.row.columns:
            records.append(
                {
                    "table": table,
                    "row": r.row.label,
                    "key": r.row.key,
                    "split": r.split,
                    "metric": m,
                    "unit": UNITS[m],
                    "value": r.values.get(m),
                    "std": r.std.get(m),
                    "std_kind": STD_KIND if r.std.get(m) is not None else None,
                    "n_seeds": len(r.seeds),
                    "seeds": r.seeds,
                    "runs": r.runs,
                    "per_run": None if r.per_run is None else r.per_run[m],
                    "ensemble": r.row.ensemble,
                    "combine": r.combine,
                    "ci95": list(r.ci95[m]) if m in r.ci95 else None,
                    "ci95_of": r.ci_of if m in r.ci95 else None,
                    "paper": r.row.paper.get(m),
                }
            )
    return records


def build_tables(
    done: Mapping[str, Sequence[Run]],
    seeds: int,
    out_dir: str | Path,
    scorer: Scorer,
    wall: Callable[[], str] = lambda: "",
) -> dict[str, Path]:
    """Write table1.md, table2.md and results.json from the finished runs, config -> runs.

    `wall()` gives the caption's sentence on time spent, asked for when a table is written.
    """
    out_dir = Path(out_dir)
    done = {c: sorted(runs, key=lambda r: r.seed) for c, runs in done.items()}
    any_run = next((r for runs in done.values() for r in runs), None)
    records: list[dict[str, Any]] = []
    paths = {}
    for split, (number, rows) in TABLES.items():
        floors = scorer.floors(split) if any(not row.configs for row in rows) else {}
        scored_rows = [
            floor_row(row, split, floors)
            if not row.configs
            else score_row(row, split, done, scorer)
            for row in rows
        ]
        results = [r for r in scored_rows if r is not None]
        scored = scorer.single(any_run, split) if any_run else None
        path = out_dir / f"table{number}.md"
        write_text(
            path, markdown_table(results, caption(number, split, results, seeds, wall(), scored))
        )
        paths[f"table{number}"] = path
        records += result_records(results, number)
    paths["results"] = out_dir / "results.json"
    write_text(paths["results"], json.dumps(records, indent=1) + "\n")
    return paths
