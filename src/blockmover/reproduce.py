"""`blockmover reproduce`: train every run of the paper's Tables 1 and 2, then build both tables.

Table 1 (section "Ablation Results", dev split) and Table 2 (section "Final Test Results", test
split) of Tan & Bansal (2018). Three steps, each reading only what the one before left on disk:

1. **Train** (`train_runs`): every table config x seeds 0..N-1 is a run folder
   `{runs}/{config}-{seed}`. Finished folders are reused, unfinished ones resume from their
   `state.pt`, missing ones are trained, as `blockmover train` subprocesses (one CPU thread each,
   up to `jobs` at once, headline configs first, then the longest runs first).
2. **Score** (`run_errors`): each run's per-example errors on dev and test, cached in the run
   folder as `eval-{split}.json` and recomputed when `best.safetensors` is newer.
3. **Tabulate** (`build_tables`): single-model rows as mean ± sample std (ddof=1) over seeds,
   ensemble rows (section "Final Test Results", 8-model ensembles) as the ensemble's number, the
   paper's number beside ours, and for the headline rows of Table 2 a 95% bootstrap interval
   over moves (`bootstrap_moves`): the test split is 80 moves with 9 instructions each, and the
   instructions of one move share their world, source and target, so they are not independent.

Ours, not the paper's: how an ensemble joins its members' targets (mean or elementwise median)
is chosen per ensemble row by the lower dev target mean, then applied to test; the tables say
which. The paper does not say how its ensembles combine targets.
"""

from __future__ import annotations

import json
import math
import os
import platform
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from blockmover.checkpoint import BEST, METRICS, STATE, read_metrics, write_text
from blockmover.config import ConfigError, config_from_dict, config_to_dict, load_config
from blockmover.errors import InputError
from blockmover.metrics import METRIC_NAMES
from blockmover.paper import TABLE1_DEV, TABLE2_TEST

HEADLINE = ("full", "sampling")  # Table 2's models: trained first
TABLE_CONFIGS = (
    "full",
    "sampling",
    "dual",
    "last-hidden",
    "position-only",
    "non-joint",
    "sampling-vanilla",
    "bisk-ffn",
    "bisk-rnn",
)
# The other configs, longest run first (the per-config run times are in the README's Tables
# section), so that each seed's short runs fill the lanes last and the final run of a seed does
# not leave the other lanes idle for long.
LONGEST_FIRST = (
    "non-joint",
    "sampling-vanilla",
    "bisk-rnn",
    "position-only",
    "bisk-ffn",
    "dual",
    "last-hidden",
)
SPLITS = ("dev", "test")
COLUMNS = ("source_acc", "source_median", "source_mean", "target_median", "target_mean")
SOURCE = COLUMNS[:3]
TARGET = COLUMNS[3:]
UNITS = {"source_acc": "fraction", **{k: "block lengths" for k in METRIC_NAMES[1:]}}
CI_METRICS = ("source_acc", "target_mean")
EVAL_FORMAT = 1  # bump when eval-{split}.json changes shape
STD_KIND = "sample standard deviation (ddof=1)"


def table_configs() -> list[str]:
    """The configs the tables need that are shipped (bisk-ffn/rnn only once they exist)."""
    from blockmover.config import shipped_configs

    shipped = shipped_configs()
    return [name for name in TABLE_CONFIGS if name in shipped]


# ---------------------------------------------------------------------------------------------
# 1. Training


@dataclass(frozen=True)
class RunSpec:
    """One run of the tables: a config, a seed, its folder and its epoch budget."""

    config: str
    seed: int
    folder: Path
    epochs: int
    expected: str  # the run's config as canonical JSON, to tell a foreign folder from ours

    @property
    def name(self) -> str:
        return self.folder.name


def plan_runs(
    configs: Sequence[str], seeds: int, runs_dir: str | Path, overrides: Sequence[str] = ()
) -> list[RunSpec]:
    """Every (config, seed) run, headline configs first (their seeds interleaved, so an early
    stop still leaves seed 0 of both), then the ablations seed by seed, longest first."""
    runs_dir = Path(runs_dir)

    def spec(config: str, seed: int) -> RunSpec:
        cfg = load_config(config, [*overrides, f"seed={seed}"])
        return RunSpec(
            config,
            seed,
            runs_dir / f"{config}-{seed}",
            cfg.train.epochs,
            _canonical(config_to_dict(cfg)),
        )

    headline = [c for c in HEADLINE if c in configs]
    rest = sorted(
        (c for c in configs if c not in HEADLINE),
        key=lambda c: LONGEST_FIRST.index(c) if c in LONGEST_FIRST else len(LONGEST_FIRST),
    )
    return [spec(c, s) for s in range(seeds) for c in headline] + [
        spec(c, s) for s in range(seeds) for c in rest
    ]


def _canonical(values: dict[str, Any]) -> str:
    """A config as JSON, without the settings that do not change a run's numbers' meaning
    (threads) or that a resumed run may raise (epochs)."""
    train = {k: v for k, v in values["train"].items() if k not in ("threads", "epochs")}
    return json.dumps({**values, "train": train}, sort_keys=True)


def epochs_done(folder: Path) -> int:
    """Finished epochs of a run folder (lines of its metrics log)."""
    return len(read_metrics(folder))


def is_done(spec: RunSpec) -> bool:
    """All epochs logged, a best checkpoint, and the last epoch's state saved after its log line
    (train writes the state last, so an older state means the epoch was cut short)."""
    folder = spec.folder
    if epochs_done(folder) < spec.epochs or not (folder / BEST).exists():
        return False
    state = folder / STATE
    return not state.exists() or state.stat().st_mtime >= (folder / METRICS).stat().st_mtime


def foreign_config(spec: RunSpec) -> str | None:
    """Why the folder cannot be this run (it holds another config), or None."""
    path = spec.folder / "config.json"
    if not path.exists():
        return None
    try:
        saved = _canonical(config_to_dict(config_from_dict(json.loads(path.read_text()))))
    except (ConfigError, json.JSONDecodeError) as e:
        return f"its config.json cannot be read ({e})"
    if saved == spec.expected:
        return None
    ours, theirs = json.loads(spec.expected), json.loads(saved)
    differ = [
        f"{section}.{key}"
        for section in ours
        if isinstance(ours[section], dict)
        for key in ours[section]
        if ours[section][key] != theirs.get(section, {}).get(key)
    ] + [k for k in ours if not isinstance(ours[k], dict) and ours[k] != theirs.get(k)]
    return f"it holds a run of another config (differs in {', '.join(differ) or '?'})"


@dataclass
class TrainReport:
    """What `train_runs` did: runs reused, trained (or resumed), and failed with a reason."""

    reused: list[str] = field(default_factory=list)
    trained: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0


@dataclass
class _Job:
    spec: RunSpec
    process: subprocess.Popen
    log: Any
    started: float
    first_epoch: int


def _train_command(
    spec: RunSpec, data_dir: str | Path | None, device: str, overrides: Sequence[str]
) -> list[str]:
    threads = 1  # one per process: the runs themselves are the parallelism
    command = [sys.executable, "-m", "blockmover.cli", "train", "--config", spec.config]
    command += ["--seed", str(spec.seed), "--out", str(spec.folder), "--quiet"]
    command += ["--device", device]
    for item in [f"train.threads={threads}", *overrides]:
        command += ["--set", item]
    if data_dir is not None:
        command += ["--data-dir", str(data_dir)]
    return command


def _tail(path: Path, lines: int = 15) -> str:
    try:
        text = path.read_text(errors="replace").rstrip().splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(text[-lines:]) or "(empty log)"


def _duration(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}" if hours else f"{rest // 60}:{rest % 60:02d}"


class _Progress:
    """The live display: runs training with their epoch, runs done / total, elapsed, time left.

    Time left = the epochs still to train, each costing the seconds per epoch measured on this
    config's finished runs (else any finished run's, else the running runs' logged epochs), spread
    over the parallel jobs.
    """

    def __init__(self, total: int, done: int, jobs: int) -> None:
        self.total, self.done, self.jobs = total, done, jobs
        self.began = time.perf_counter()
        self.per_epoch: dict[str, list[float]] = {}  # config -> wall seconds per epoch

    def finished(self, job: _Job) -> None:
        epochs = max(1, job.spec.epochs - job.first_epoch)
        spent = time.perf_counter() - job.started
        self.per_epoch.setdefault(job.spec.config, []).append(spent / epochs)

    def _epoch_seconds(self, config: str, running: list[_Job]) -> float | None:
        if self.per_epoch.get(config):
            return statistics.mean(self.per_epoch[config])
        every = [s for values in self.per_epoch.values() for s in values]
        if every:
            return statistics.mean(every)
        logged = [
            r["seconds"]
            for job in running
            for r in read_metrics(job.spec.folder)[job.first_epoch :]
        ]
        # a logged epoch excludes start-up and dev scoring; 1.2 covers them roughly
        return 1.2 * statistics.mean(logged) if logged else None

    def render(self, running: list[_Job], pending: list[RunSpec], failed: int) -> Group:
        table = Table("training", "epoch", "time", box=None, pad_edge=False)
        left = 0.0
        for job in running:
            k = epochs_done(job.spec.folder)
            table.add_row(
                job.spec.name,
                f"{k}/{job.spec.epochs}",
                _duration(time.perf_counter() - job.started),
            )
            per = self._epoch_seconds(job.spec.config, running)
            left += math.inf if per is None else per * max(0, job.spec.epochs - k)
        for spec in pending:
            per = self._epoch_seconds(spec.config, running)
            left += math.inf if per is None else per * spec.epochs
        lanes = max(1, min(self.jobs, len(running) + len(pending)))
        status = (
            f"runs done {self.done}/{self.total}"
            + (f", {failed} failed" if failed else "")
            + f"  ·  elapsed {_duration(time.perf_counter() - self.began)}"
            + f"  ·  left ≈ {_duration(left / lanes) if math.isfinite(left) else 'estimating…'}"
        )
        status_line = Text(status, style="bold")
        return Group(table, status_line) if running else Group(status_line)


def train_runs(
    specs: Sequence[RunSpec],
    jobs: int | None = None,
    data_dir: str | Path | None = None,
    device: str = "cpu",
    overrides: Sequence[str] = (),
    console: Console | None = None,
    poll: float = 0.5,
) -> TrainReport:
    """Train the runs that are not done, `jobs` subprocesses at a time.

    A failed run is reported with the tail of its log and the others go on. Ctrl-C (or
    KeyboardInterrupt) interrupts every child, waits for it to exit, and re-raises: the folders
    resume where they stopped next time.
    """
    console = console or Console(stderr=True)
    jobs = max(1, jobs or os.cpu_count() or 1)
    report = TrainReport()
    began = time.perf_counter()
    pending: list[RunSpec] = []
    for spec in specs:
        reason = foreign_config(spec)
        if reason:
            report.failed[spec.name] = (
                f"{spec.folder}: {reason}; move it away or give another --runs"
            )
            console.print(f"[bold red]{spec.name}:[/] {report.failed[spec.name]}", highlight=False)
        elif is_done(spec):
            report.reused.append(spec.name)
        else:
            pending.append(spec)
    progress = _Progress(len(specs), len(report.reused), jobs)
    running: list[_Job] = []
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    try:
        with Live(
            progress.render(running, pending, len(report.failed)),
            console=console,
            refresh_per_second=4,
            transient=False,
        ) as live:
            while pending or running:
                while pending and len(running) < jobs:
                    spec = pending.pop(0)
                    spec.folder.mkdir(parents=True, exist_ok=True)
                    log = (spec.folder / "train.log").open("w")
                    process = subprocess.Popen(
                        _train_command(spec, data_dir, device, overrides),
                        stdout=log,
                        stderr=subprocess.STDOUT,
                        env=env,
                        start_new_session=True,  # Ctrl-C reaches us only; we stop the children
                    )
                    running.append(
                        _Job(spec, process, log, time.perf_counter(), epochs_done(spec.folder))
                    )
                for job in list(running):
                    code = job.process.poll()
                    if code is None:
                        continue
                    running.remove(job)
                    job.log.close()
                    if code == 0 and is_done(job.spec):
                        progress.finished(job)
                        progress.done += 1
                        report.trained.append(job.spec.name)
                    else:
                        why = f"exit code {code}" if code else "it ended without finishing"
                        report.failed[job.spec.name] = why
                        live.console.print(
                            f"[bold red]{job.spec.name} failed ({why}); the last lines of "
                            f"{job.spec.folder / 'train.log'}:[/]\n{_tail(job.spec.folder / 'train.log')}",
                            highlight=False,
                        )
                live.update(progress.render(running, pending, len(report.failed)))
                if running:
                    time.sleep(poll)
    except KeyboardInterrupt:
        _stop(running)
        raise
    finally:
        report.seconds = time.perf_counter() - began
    return report


def _stop(running: list[_Job], grace: float = 30.0) -> None:
    """Interrupt the children (they save nothing half-done) and wait; kill any that hang."""
    for job in running:
        if job.process.poll() is None:
            job.process.send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for job in running:
        try:
            job.process.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            job.process.kill()
            job.process.wait()
        job.log.close()


# ---------------------------------------------------------------------------------------------
# 2. Scoring


@dataclass
class Scored:
    """One run's (or ensemble's) errors on a split, with each example's move."""

    metrics: dict[str, float]
    errors: dict[str, np.ndarray]
    moves: list[tuple[str, int]]  # (scene, start) per example


def _scored(result) -> Scored:
    moves = [(ex.scene, ex.start) for ex in result.examples]
    return Scored(dict(result.metrics), result.errors, moves)


def run_errors(
    folder: str | Path, split: str, data_dir: str | Path | None = None, device: str = "cpu"
) -> Scored:
    """A run's per-example errors on a split, from `eval-{split}.json` when it is newer than
    `best.safetensors`, else computed and cached there."""
    from blockmover.evaluate import evaluate_members, load_runs

    folder = Path(folder)
    cache = folder / f"eval-{split}.json"
    best = folder / BEST
    if cache.exists() and cache.stat().st_mtime >= best.stat().st_mtime:
        saved = json.loads(cache.read_text())
        if saved.get("format") == EVAL_FORMAT:
            return Scored(
                saved["metrics"],
                {k: np.asarray(v) for k, v in saved["errors"].items()},
                [(m[0], int(m[1])) for m in saved["examples"]],
            )
    result = evaluate_members(load_runs([folder], device), split, data_dir)
    write_text(
        cache,
        json.dumps(
            {
                "format": EVAL_FORMAT,
                "split": split,
                "metrics": result.metrics,
                "examples": [[ex.scene, ex.start, ex.note] for ex in result.examples],
                "errors": {k: v.tolist() for k, v in result.errors.items()},
            }
        ),
    )
    return _scored(result)


def bootstrap_moves(
    errors: Mapping[str, np.ndarray],
    moves: Sequence[Hashable],
    resamples: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, tuple[float, float]]:
    """Percentile bootstrap interval of source accuracy and target mean, resampling *moves*.

    `errors` holds per-example `source_correct` and `target_error` (metrics.example_errors);
    `moves[i]` names example i's move, e.g. (scene, start). Each resample draws as many moves as
    there are, with replacement, and scores all the instructions of the moves drawn.
    """
    ids: dict[Hashable, int] = {}
    index = np.array([ids.setdefault(m, len(ids)) for m in moves])  # (E,) move of each example
    counts = np.bincount(index, minlength=len(ids)).astype(np.float64)  # (M,)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(ids), size=(resamples, len(ids)))  # (R, M) moves drawn
    low, high = 100 * (1 - level) / 2, 100 * (1 + level) / 2
    intervals = {}
    for metric, key in (("source_acc", "source_correct"), ("target_mean", "target_error")):
        sums = np.bincount(index, weights=np.asarray(errors[key], np.float64), minlength=len(ids))
        stats = sums[draws].sum(1) / counts[draws].sum(1)  # (R,)
        lo, hi = np.percentile(stats, [low, high])
        intervals[metric] = (float(lo), float(hi))
    return intervals


# ---------------------------------------------------------------------------------------------
# 3. Tables


@dataclass(frozen=True)
class RowSpec:
    """A row of a table: the paper's label, its key in paper.py, the configs it is made of."""

    label: str
    key: str
    configs: tuple[str, ...]
    ensemble: bool = False
    columns: tuple[str, ...] = COLUMNS
    headline: bool = False  # gets a bootstrap interval


TABLE1 = (
    RowSpec("Position Features Only", "position-only", ("position-only",)),
    RowSpec("Last Hidden State Attention", "last-hidden", ("last-hidden",)),
    RowSpec("Dual Attention", "dual", ("dual",)),
    RowSpec("Annealed Sampling Loss", "sampling", ("sampling",)),
    RowSpec("Non-Joint Training for Source", "non-joint-source", ("non-joint",), columns=SOURCE),
    RowSpec("Non-Joint Training for Target", "non-joint-target", ("non-joint",), columns=TARGET),
    RowSpec("Full Model (Expectation)", "full", ("full",)),
    RowSpec("Expectation Model w/ Ensemble", "full-ensemble", ("full",), ensemble=True),
    RowSpec("Sampling Model w/ Ensemble", "sampling-ensemble", ("sampling",), ensemble=True),
    RowSpec(
        "Vanilla sampling (footnote)", "sampling-vanilla", ("sampling-vanilla",), columns=TARGET
    ),
)
TABLE2 = (
    RowSpec("End-to-End FFN (Bisk et al. 2016; our re-implementation)", "bisk-ffn", ("bisk-ffn",)),
    RowSpec("End-to-End RNN (Bisk et al. 2016; our re-implementation)", "bisk-rnn", ("bisk-rnn",)),
    RowSpec("Our Expectation Model", "full", ("full",), headline=True),
    RowSpec("Our Sampling Model", "sampling", ("sampling",), headline=True),
    RowSpec(
        "Our Expectation Model w/ Ensemble",
        "full-ensemble",
        ("full",),
        ensemble=True,
        headline=True,
    ),
    RowSpec(
        "Our Sampling Model w/ Ensemble",
        "sampling-ensemble",
        ("sampling",),
        ensemble=True,
        headline=True,
    ),
    RowSpec(
        "CNN + Dual Attention Ensembles",
        "cnn-dual-ensemble",
        ("full", "dual"),
        ensemble=True,
        headline=True,
    ),
)
FLOOR_LABELS = {
    "board-centre": "Board centre (0, 0.1, 0) as target (floor)",
    "random-source": "Random source block (floor)",
}


@dataclass
class RowResult:
    """One row's numbers: per metric a value (mean over seeds, or the ensemble's), a std or
    None, an interval or None; which runs made it, and the paper's row."""

    spec: RowSpec
    split: str
    values: dict[str, float | None]
    std: dict[str, float | None]
    runs: list[str]
    seeds: list[int]
    paper: dict[str, float | None]
    ci95: dict[str, tuple[float, float]] = field(default_factory=dict)
    ci_of: str | None = None  # the run (or "ensemble") the interval is computed on
    combine: str | None = None  # ensembles: how targets were joined


def mean_std(values: Sequence[float]) -> tuple[float, float | None]:
    """Mean and sample standard deviation (ddof=1; None for a single value)."""
    mean = float(np.mean(values))
    return mean, (float(np.std(values, ddof=1)) if len(values) > 1 else None)


def format_cell(metric: str, value: float | None, std: float | None = None) -> str:
    """`52.3 ± 1.1%` for accuracy (a fraction), `3.12 ± 0.05` for distances; `–` if missing."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if metric == "source_acc":
        text = f"{100 * value:.1f}"
        return f"{text} ± {100 * std:.1f}%" if std is not None else f"{text}%"
    return f"{value:.2f} ± {std:.2f}" if std is not None else f"{value:.2f}"


def format_interval(metric: str, interval: tuple[float, float] | None) -> str:
    if interval is None:
        return ""
    lo, hi = interval
    if metric == "source_acc":
        return f"[{100 * lo:.1f}, {100 * hi:.1f}]%"
    return f"[{lo:.2f}, {hi:.2f}]"


class _Evaluator:
    """Scores runs and ensembles once each, for both tables."""

    def __init__(self, done: dict[str, list[RunSpec]], data_dir, device: str) -> None:
        self.done, self.data_dir, self.device = done, data_dir, device
        self.singles: dict[tuple[str, str], Scored] = {}
        self.ensembles: dict[tuple[tuple[str, ...], str, str], Scored] = {}
        self.combines: dict[tuple[str, ...], dict[str, float]] = {}  # dev target mean per combine

    def single(self, spec: RunSpec, split: str) -> Scored:
        key = (str(spec.folder), split)
        if key not in self.singles:
            self.singles[key] = run_errors(spec.folder, split, self.data_dir, self.device)
        return self.singles[key]

    def members(self, configs: tuple[str, ...]) -> list[RunSpec]:
        return [s for c in configs for s in self.done.get(c, [])]

    def ensemble(self, configs: tuple[str, ...], split: str, combine: str) -> Scored:
        key = (configs, split, combine)
        if key not in self.ensembles:
            from blockmover.evaluate import evaluate_members, load_runs

            members = load_runs([s.folder for s in self.members(configs)], self.device)
            result = evaluate_members(members, split, self.data_dir, combine=combine)
            self.ensembles[key] = _scored(result)
        return self.ensembles[key]

    def best_combine(self, configs: tuple[str, ...]) -> str:
        """The target combination with the lower dev target mean (ties: mean)."""
        from blockmover.predict import COMBINES

        if configs not in self.combines:
            self.combines[configs] = {
                c: self.ensemble(configs, "dev", c).metrics["target_mean"] for c in COMBINES
            }
        scores = self.combines[configs]
        return min(scores, key=lambda c: (scores[c], c != "mean"))


def score_row(
    spec: RowSpec, split: str, evaluator: _Evaluator, paper: dict[str, float | None]
) -> RowResult | None:
    """A row's numbers, or None when one of its configs has no finished run (or an ensemble
    has fewer than 2 members)."""
    if not all(evaluator.done.get(c) for c in spec.configs):
        return None
    runs = evaluator.members(spec.configs)
    if spec.ensemble and len(runs) < 2:
        return None
    names, seeds = [s.name for s in runs], sorted({s.seed for s in runs})
    if spec.ensemble:
        combine = evaluator.best_combine(spec.configs)
        scored = evaluator.ensemble(spec.configs, split, combine)
        row = RowResult(
            spec,
            split,
            {m: scored.metrics[m] for m in spec.columns},
            dict.fromkeys(spec.columns),
            names,
            seeds,
            paper,
            combine=combine,
        )
        if spec.headline:
            row.ci95, row.ci_of = _intervals(scored, spec.columns), "ensemble"
        return row
    per_run = [evaluator.single(s, split).metrics for s in runs]
    values: dict[str, float | None] = {}
    std: dict[str, float | None] = {}
    for m in spec.columns:
        values[m], std[m] = mean_std([r[m] for r in per_run])
    row = RowResult(spec, split, values, std, names, seeds, paper)
    if spec.headline:
        first = runs[0]  # seed 0 when it is there (runs are in seed order)
        row.ci95 = _intervals(evaluator.single(first, split), spec.columns)
        row.ci_of = first.name
    return row


def _intervals(scored: Scored, columns: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    intervals = bootstrap_moves(scored.errors, scored.moves)
    return {m: v for m, v in intervals.items() if m in columns}


def floor_rows(split: str, data_dir) -> list[RowResult]:
    """The trivial floors of Table 2 (`blockmover.floors`), if that module is there."""
    try:
        from blockmover.floors import floor_metrics
    except ImportError:
        return []
    rows = []
    for key, metrics in floor_metrics(split, data_dir).items():
        spec = RowSpec(FLOOR_LABELS.get(key, key), key, ())
        values = {m: (None if metrics.get(m) is None else float(metrics[m])) for m in COLUMNS}
        paper = TABLE2_TEST.get(key) or dict.fromkeys(COLUMNS)
        rows.append(RowResult(spec, split, values, dict.fromkeys(COLUMNS), [], [], paper))
    return rows


def _machine() -> str:
    import torch

    cpu = platform.processor() or platform.machine()
    return (
        f"{platform.platform()}, {os.cpu_count()} CPUs ({cpu}), Python "
        f"{platform.python_version()}, torch {torch.__version__}"
    )


def _caption(
    table: int,
    split: str,
    rows: list[RowResult],
    seeds: int,
    wall: str,
    scored: Scored | None,
) -> str:
    size = f"{len(scored.moves)} instructions in {len(set(scored.moves))} moves" if scored else ""
    combines = [f"{r.spec.label}: {r.combine}" for r in rows if r.combine is not None]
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
    header = "| Model | n | Source accuracy | Source median | Source mean | Target median | Target mean |"
    lines = [caption, "", header, "|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [
            format_cell(m, r.values.get(m), r.std.get(m)) if m in r.values else "" for m in COLUMNS
        ]
        n = str(len(r.runs)) if r.runs else ""
        lines.append(f"| {r.spec.label} | {n} | " + " | ".join(cells) + " |")
        if any(r.paper.get(m) is not None for m in r.spec.columns):
            paper = [format_cell(m, r.paper.get(m)) if m in r.spec.columns else "" for m in COLUMNS]
            lines.append("| *paper* | | " + " | ".join(paper) + " |")
        if r.ci95:
            ci = [format_interval(m, r.ci95.get(m)) for m in COLUMNS]
            of = "ensemble" if r.ci_of == "ensemble" else f"{r.ci_of} run"
            lines.append(f"| *95% CI ({of})* | | " + " | ".join(ci) + " |")
    return "\n".join(lines) + "\n"


def result_records(rows: list[RowResult], table: int) -> list[dict[str, Any]]:
    """Every number of a table as one flat record."""
    records = []
    for r in rows:
        for m in r.spec.columns:
            records.append(
                {
                    "table": table,
                    "row": r.spec.label,
                    "key": r.spec.key,
                    "split": r.split,
                    "metric": m,
                    "unit": UNITS[m],
                    "value": r.values.get(m),
                    "std": r.std.get(m),
                    "std_kind": STD_KIND if r.std.get(m) is not None else None,
                    "n_seeds": len(r.seeds),
                    "seeds": r.seeds,
                    "runs": r.runs,
                    "ensemble": r.spec.ensemble,
                    "combine": r.combine,
                    "ci95": list(r.ci95[m]) if m in r.ci95 else None,
                    "ci95_of": r.ci_of if m in r.ci95 else None,
                    "paper": r.paper.get(m),
                }
            )
    return records


def build_tables(
    specs: Sequence[RunSpec],
    seeds: int,
    out_dir: str | Path,
    data_dir: str | Path | None = None,
    device: str = "cpu",
    wall: Callable[[], str] = lambda: "",
) -> dict[str, Path]:
    """Score the finished runs among `specs` and write table1.md, table2.md and results.json.

    `wall()` gives the caption's sentence on time spent, asked for when a table is written.
    """
    out_dir = Path(out_dir)
    done: dict[str, list[RunSpec]] = {}
    for spec in specs:
        if is_done(spec) and foreign_config(spec) is None:
            done.setdefault(spec.config, []).append(spec)
    for runs in done.values():
        runs.sort(key=lambda s: s.seed)
    evaluator = _Evaluator(done, data_dir, device)
    records: list[dict[str, Any]] = []
    paths = {}
    for number, split, row_specs, published in (
        (1, "dev", TABLE1, TABLE1_DEV),
        (2, "test", TABLE2, TABLE2_TEST),
    ):
        rows = floor_rows(split, data_dir) if number == 2 else []
        for row_spec in row_specs:
            paper = published.get(row_spec.key) or dict.fromkeys(COLUMNS)
            row = score_row(row_spec, split, evaluator, paper)
            if row is not None:
                rows.append(row)
        any_run = next((s for runs in done.values() for s in runs), None)
        scored = evaluator.single(any_run, split) if any_run else None
        caption = _caption(number, split, rows, seeds, wall(), scored)
        path = out_dir / f"table{number}.md"
        write_text(path, markdown_table(rows, caption))
        paths[f"table{number}"] = path
        records += result_records(rows, number)
    paths["results"] = out_dir / "results.json"
    write_text(paths["results"], json.dumps(records, indent=1) + "\n")
    return paths


# ---------------------------------------------------------------------------------------------


@dataclass
class ReproduceReport:
    """What `reproduce` did, and where the tables are."""

    training: TrainReport
    paths: dict[str, Path]
    seconds: float

    @property
    def failed(self) -> dict[str, str]:
        return self.training.failed


def reproduce(
    seeds: int = 8,
    out: str | Path = "results",
    runs: str | Path = "runs",
    jobs: int | None = None,
    data_dir: str | Path | None = None,
    configs: Sequence[str] | None = None,
    device: str = "cpu",
    overrides: Sequence[str] = (),
    console: Console | None = None,
) -> ReproduceReport:
    """Train what is missing of Tables 1 and 2 for seeds 0..seeds-1, then write the tables.

    `configs` restricts to some of the table configs; `overrides` (`key=value`, as `train --set`)
    go to every run, for tests with tiny models. Failed runs are left out of the tables and listed
    in the report.
    """
    console = console or Console(stderr=True)
    available = table_configs()
    chosen = list(configs) if configs else available
    unknown = [c for c in chosen if c not in available]
    if unknown:
        raise InputError(
            f"--configs: {', '.join(unknown)} not among the table configs ({', '.join(available)})"
        )
    if seeds < 1:
        raise InputError("--seeds must be at least 1")
    began = time.perf_counter()
    specs = plan_runs(chosen, seeds, runs, overrides)
    training = train_runs(specs, jobs, data_dir, device, overrides, console)
    epoch_seconds = sum(r.get("seconds", 0.0) for s in specs for r in read_metrics(s.folder))

    def wall() -> str:
        return (
            f"Wall time of this `blockmover reproduce`: {_duration(time.perf_counter() - began)} "
            f"(trained or resumed {len(training.trained)} runs, reused {len(training.reused)}, "
            f"failed {len(training.failed)}; {jobs or os.cpu_count()} training processes at once"
            f"); the epochs logged in the run folders took {_duration(epoch_seconds)} summed."
        )

    paths = build_tables(specs, seeds, out, data_dir, device, wall)
    for name, path in paths.items():
        console.print(f"wrote {name}: {path}", highlight=False)
    return ReproduceReport(training, paths, time.perf_counter() - began)
