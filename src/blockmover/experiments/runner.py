"""`blockmover reproduce`: train every run of the paper's Tables 1 and 2, then build both tables.

Every table config x seeds 0..N-1 is a run folder `{runs}/{config}-{seed}`. Finished folders are
reused, unfinished ones resume from their `state.pt`, missing ones are trained, each as one Ray
task (one CPU and one torch thread by default, up to `jobs` at once, headline configs first, then
the longest runs first) on a Ray started here or on a cluster (`address`). Then
`blockmover.tables` writes the tables from the finished folders, in this process.

`train_runs(specs, jobs, ...)` is the engine's interface: train these (config, seed, folder) runs,
N at a time, in the order given, with progress; retries, cancellation and placement are Ray's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import statistics
import sys
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from blockmover.checkpoint import BEST, METRICS, STATE, read_metrics
from blockmover.config import ConfigError, config_from_dict, config_to_dict, load_config
from blockmover.download import ENV_DATA
from blockmover.errors import BlockmoverError, InputError, Interrupted
from blockmover.experiments.tables import Run, Scorer, build_tables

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
BEYOND_PAPER = ("best",)  # configs of our own rows: trained only when --configs names them
# The other configs, longest run first, so that each seed's short runs fill the lanes last and the
# final run leaves the other lane idle for as short a time as possible (measured times: docs/results.md).
LONGEST_FIRST = (
    "non-joint",
    "sampling-vanilla",
    "bisk-rnn",
    "position-only",
    "bisk-ffn",
    "dual",
    "last-hidden",
)


def table_configs() -> list[str]:
    """The configs the tables need that are shipped (bisk-ffn/rnn only once they exist)."""
    from blockmover.config import shipped_configs

    shipped = shipped_configs()
    return [name for name in TABLE_CONFIGS if name in shipped]


# ---------------------------------------------------------------------------------------------
# 1. Training


@dataclass(frozen=True)
class RunSpec:
    """One run of the tables: a config, a seed, its folder and its epoch budget; `overrides`
    are this run's own `key=value` settings (a k-fold arm's), applied before the call's."""

    config: str
    seed: int
    folder: Path
    epochs: int
    expected: str  # the run's config as canonical JSON, to tell a foreign folder from ours
    overrides: tuple[str, ...] = ()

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


def plan_fold_runs(
    arms: Mapping[str, tuple[str, Sequence[str]]],
    folds: int,
    seeds: Sequence[int],
    runs_dir: str | Path,
    overrides: Sequence[str] = (),
) -> list[RunSpec]:
    """The scene-grouped k-fold runs of some arms (name -> (config, its `key=value` settings)):
    every arm, fold and seed, in folders `NAME-foldF-S` (what `blockmover compare --folds`
    pairs), arm by arm, so that a stopped sweep leaves whole arms."""
    runs_dir = Path(runs_dir)
    specs = []
    for arm, (config, settings) in arms.items():
        for seed in seeds:
            for fold in range(folds):
                own = (*settings, f"train.folds={folds}", f"train.fold={fold}")
                cfg = load_config(config, [*own, *overrides, f"seed={seed}"])
                folder = runs_dir / f"{arm}-fold{fold}-{seed}"
                expected = _canonical(config_to_dict(cfg))
                specs.append(RunSpec(config, seed, folder, cfg.train.epochs, expected, own))
    return specs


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
    at_once: int = 0  # the most runs training at the same time


def _train_task(
    spec: RunSpec,
    overrides: Sequence[str],
    data_dir: str | None,
    device: str,
    board: Any,
) -> dict[str, Any]:
    """One Ray task: train `spec` into its folder with the project's `train()`, in this worker.

    In the worker rather than in a `blockmover train` subprocess: Ray's fault model then applies
    as it is. A worker or node that dies is a system failure Ray retries, and the retry resumes
    from the folder; the folder's flock is held by the worker itself, so the kernel frees it
    whenever Ray kills the worker (cancel, node loss, the driver's death); and an error of the run
    comes back as the exception itself, which is not retried. Each attempt is noted in the run's
    `train.log`, with the error if there is one.
    """
    import ray

    from blockmover.experiments.cluster import node_label, wait_for_lock
    from blockmover.train import train

    node = node_label(ray)
    board.started(spec.name, node)
    spec.folder.mkdir(parents=True, exist_ok=True)
    log = spec.folder / "train.log"
    with log.open("a") as f:  # appended: a refused attempt must not cut the holder's log
        f.write(f"[{time.strftime('%Y-%m-%d %H:%M:%S')}] attempt on {node}, pid {os.getpid()}\n")
    wait_for_lock(spec.folder)
    began = time.perf_counter()
    try:
        first = epochs_done(spec.folder)
        cfg = load_config(spec.config, [*spec.overrides, *overrides, f"seed={spec.seed}"])
        train(cfg, spec.folder, data_dir, device, progress=False)
    except BlockmoverError as err:
        with log.open("a") as f:
            f.write(f"error: {err}\n")
        raise
    except Exception:
        with log.open("a") as f:
            f.write(traceback.format_exc())
        raise
    seconds = time.perf_counter() - began
    with log.open("a") as f:
        f.write(f"trained epochs {first}-{spec.epochs - 1} in {seconds:.1f} s\n")
    return {"seconds": seconds, "epochs": spec.epochs - first, "node": node}


class _Board:
    """A Ray actor the tasks tell when they start (and where), so that the display can tell runs
    running from runs queued by Ray for want of a free CPU."""

    def __init__(self) -> None:
        self.started: dict[str, tuple[str, float]] = {}

    def start(self, name: str, node: str) -> None:
        self.started[name] = (node, time.time())

    def snapshot(self) -> dict[str, tuple[str, float]]:
        return dict(self.started)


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


@dataclass
class _Running:
    """A run submitted to Ray: training, or queued by Ray until a CPU is free."""

    spec: RunSpec
    submitted: float


class _Progress:
    """The live display: the runs training (node, epoch, time), then runs queued, running, done
    and failed, elapsed, and time left.

    Time left is the mean duration of the runs finished so far, per epoch (so that a resumed run
    counts for what it trained) and per config where that config has finished runs, times the
    epochs still to train, spread over the runs that can train at once. Before the first run
    finishes it says so.
    """

    def __init__(self, total: int, done: int) -> None:
        self.total, self.done, self.failed = total, done, 0
        self.began = time.perf_counter()
        self.per_epoch: dict[str, list[float]] = {}  # config -> seconds per epoch, finished runs

    def finished(self, spec: RunSpec, result: dict[str, Any]) -> None:
        self.done += 1
        epochs = max(1, int(result.get("epochs", spec.epochs)))
        self.per_epoch.setdefault(spec.config, []).append(float(result["seconds"]) / epochs)

    def _epoch_seconds(self, config: str) -> float | None:
        own = self.per_epoch.get(config)
        every = [s for values in self.per_epoch.values() for s in values]
        return statistics.mean(own or every) if every else None

    def _seconds_left(self, spec: RunSpec, done: int) -> float:
        """The run's epochs still to train at its config's mean pace (inf before one finished)."""
        per = self._epoch_seconds(spec.config)
        return math.inf if per is None else per * max(0, spec.epochs - done)

    def render(
        self,
        running: list[_Running],
        started: dict[str, tuple[str, float]],
        queued: list[RunSpec],
        lanes: int,
    ) -> Group:
        table = Table("training", "node", "epoch", "time", box=None, pad_edge=False)
        left = 0.0
        waiting = list(queued)
        for run in running:
            k = epochs_done(run.spec.folder)
            left += self._seconds_left(run.spec, k)
            if run.spec.name not in started:
                waiting.append(run.spec)  # submitted, but Ray has no free CPU for it yet
                continue
            node, since = started[run.spec.name]
            table.add_row(
                escape(run.spec.name),
                escape(node),
                f"{k}/{run.spec.epochs}",
                _duration(time.time() - since),
            )
        for spec in queued:
            left += self._seconds_left(spec, epochs_done(spec.folder))
        busy = len(running) - (len(waiting) - len(queued))
        width = max(1, min(lanes, len(running) + len(queued)))
        status = (
            f"queued {len(waiting)} · running {busy} · done {self.done}/{self.total}"
            + (f" · failed {self.failed}" if self.failed else "")
            + f"  ·  elapsed {_duration(time.perf_counter() - self.began)}"
            + "  ·  left ≈ "
            + (_duration(left / width) if math.isfinite(left) else "(after the first run)")
        )
        line = Text(status, style="bold")
        return Group(table, line) if busy else Group(line)


def _why(err: BaseException) -> str:
    """A run's failure in one line: the run's own error message when it is one a user can fix,
    else the exception's type and message (its traceback is in train.log)."""
    ray_errors = getattr(sys.modules.get("ray"), "exceptions", None)
    cause = err
    if ray_errors is not None and isinstance(err, ray_errors.RayTaskError):
        cause = err.cause if isinstance(err.cause, BaseException) else err
    if isinstance(cause, BlockmoverError):
        return str(cause)
    if ray_errors is not None and isinstance(cause, ray_errors.RayError):
        first = str(cause).strip().splitlines()
        return f"{type(cause).__name__}: {first[0] if first else ''}".rstrip(": ")
    return f"{type(cause).__name__}: {cause}"


def train_runs(
    specs: Sequence[RunSpec],
    jobs: int | None = None,
    data_dir: str | Path | None = None,
    device: str = "cpu",
    overrides: Sequence[str] = (),
    console: Console | None = None,
    poll: float = 0.5,
    *,
    cpus_per_run: int = 1,
    address: str | None = None,
    max_retries: int = 3,
) -> TrainReport:
    """Train the runs that are not done, each as one Ray task, at most `jobs` at once (default:
    as many as the cluster's CPUs hold), in the order given.

    Each task reserves `cpus_per_run` CPUs and trains with as many torch threads. A task whose
    worker or node dies is retried (`max_retries`) and resumes from its folder; a run that fails
    with its own error is reported once, with the tail of its `train.log`, and the others go on.
    Ctrl-C (KeyboardInterrupt) cancels every task and re-raises: finished runs stay, unfinished
    ones resume next time. Without an open Ray session, `address` joins a cluster (whose nodes
    must all see the run folders: checked first), else a Ray is started here for the call.
    """
    console = console or Console(stderr=True)
    if cpus_per_run < 1:
        raise InputError(f"--cpus-per-run takes 1 or more, not {cpus_per_run}")
    report = TrainReport()
    began = time.perf_counter()
    pending: list[RunSpec] = []
    for spec in specs:
        reason = foreign_config(spec)
        if reason:
            report.failed[spec.name] = (
                f"{spec.folder}: {reason}; move it away or give another --runs"
            )
            console.print(
                f"[bold red]{escape(spec.name)}:[/] {escape(report.failed[spec.name])}",
                highlight=False,
            )
        elif is_done(spec):
            report.reused.append(spec.name)
        else:
            pending.append(spec)
    if not pending:  # nothing to train: no need for Ray at all
        report.seconds = time.perf_counter() - began
        return report
    from blockmover.experiments.cluster import check_shared, cluster_cpus, ray_session

    # Absolute paths: a worker's working folder is not the driver's on another node.
    pending = [dataclasses.replace(s, folder=s.folder.resolve()) for s in pending]
    data = data_dir or os.environ.get(ENV_DATA) or None
    data = str(Path(data).resolve()) if data else None
    settings = [*overrides, f"train.threads={cpus_per_run}"]  # as many threads as CPUs reserved
    progress = _Progress(len(specs), len(report.reused))
    with ray_session(address) as ray:
        if address:
            check_shared(ray, sorted({s.folder.parent for s in pending}))
        task = ray.remote(
            num_cpus=cpus_per_run,
            num_gpus=1 if device.startswith("cuda") else 0,
            max_retries=max_retries,
            retry_exceptions=False,  # a run's own error would only happen again
        )(_train_task)
        board = ray.remote(num_cpus=0)(_Board).remote()
        handle = _StartNotice(board)
        running: dict[Any, _Running] = {}
        started: dict[str, tuple[str, float]] = {}

        def lanes() -> int:
            capacity = max(1, int(cluster_cpus(ray) // cpus_per_run))
            return min(jobs, capacity) if jobs else capacity

        try:
            with Live(
                progress.render([], started, pending, 1),
                console=console,
                refresh_per_second=4,
                transient=False,
            ) as live:
                while pending or running:
                    limit = jobs or lanes()
                    while pending and len(running) < limit:
                        spec = pending.pop(0)
                        ref = task.remote(spec, settings, data, device, handle)
                        running[ref] = _Running(spec, time.time())
                    report.at_once = max(
                        report.at_once, sum(r.spec.name in started for r in running.values())
                    )
                    ready, _ = ray.wait(list(running), num_returns=1, timeout=poll)
                    for ref in ready:
                        run = running.pop(ref)
                        try:
                            result = ray.get(ref)
                        except Exception as err:  # the run's own error, or out of retries
                            _report_failure(live.console, report, progress, run.spec, _why(err))
                            continue
                        if is_done(run.spec):
                            progress.finished(run.spec, result)
                            report.trained.append(run.spec.name)
                        else:
                            why = "it ended without finishing"
                            _report_failure(live.console, report, progress, run.spec, why)
                    with contextlib.suppress(Exception):  # the board is only for the display
                        started = ray.get(board.snapshot.remote(), timeout=poll)
                    live.update(progress.render(list(running.values()), started, pending, lanes()))
            if not console.is_terminal:
                console.line()  # Live ends a terminal's last line only
        except KeyboardInterrupt as stop:
            if not console.is_terminal:
                console.line()  # Live ends a terminal's last line only
            for ref in running:
                ray.cancel(ref, force=True)  # every run file is renamed into place: safe
            with contextlib.suppress(Exception):
                ray.wait(list(running), num_returns=len(running), timeout=30)
            from blockmover.experiments.cluster import wait_for_lock

            for run in running.values():  # a write the kill cut short left its temporary file:
                wait_for_lock(run.spec.folder, timeout=10)  # the lock, once free, removes it
            raise _stopped(stop, specs, report, [r.spec.name for r in running.values()]) from None
        finally:
            report.seconds = time.perf_counter() - began
    return report


def _stopped(
    stop: KeyboardInterrupt, specs: Sequence[RunSpec], report: TrainReport, running: list[str]
) -> Interrupted:
    """Ctrl-C or SIGTERM, with what finished and how to go on."""
    signum = stop.signum if isinstance(stop, Interrupted) else None
    finished = len(report.trained) + len(report.reused)
    cut = f"; {', '.join(running)} stopped at their last finished epoch" if running else ""
    return Interrupted(
        signum,
        f"{finished} of {len(specs)} runs finished{cut}: run the same command again to resume "
        "and train the rest",
    )


class _StartNotice:
    """What a task gets of the board: `started(name, node)`, fire and forget (a lost board
    must not fail a run)."""

    def __init__(self, actor: Any) -> None:
        self.actor = actor

    def started(self, name: str, node: str) -> None:
        with contextlib.suppress(Exception):
            self.actor.start.remote(name, node)


def _report_failure(
    console: Console, report: TrainReport, progress: _Progress, spec: RunSpec, why: str
) -> None:
    report.failed[spec.name] = why
    progress.failed += 1
    console.print(
        f"[bold red]{escape(spec.name)} failed ({escape(why)}); the last lines of "
        f"{escape(str(spec.folder / 'train.log'))}:[/]\n"
        + escape(_tail(spec.folder / "train.log")),
        highlight=False,
    )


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
    cpus_per_run: int = 1,
    address: str | None = None,
) -> ReproduceReport:
    """Train what is missing of Tables 1 and 2 for seeds 0..seeds-1, then write the tables.

    `configs` restricts to some of the table configs; `overrides` (`key=value`, as `train --set`)
    go to every run, for tests with tiny models. Failed runs are left out of the tables and listed
    in the report. `cpus_per_run` and `address` go to `train_runs`.
    """
    console = console or Console(stderr=True)
    available = table_configs()
    chosen = list(configs) if configs else available
    allowed = available + list(BEYOND_PAPER)
    unknown = [c for c in chosen if c not in allowed]
    if unknown:
        raise InputError(
            f"--configs: {', '.join(unknown)} not among the table configs ({', '.join(allowed)})"
        )
    if seeds < 1:
        raise InputError("--seeds must be at least 1")
    if jobs is not None and jobs < 1:
        raise InputError(f"--jobs takes 1 or more, not {jobs}")
    if cpus_per_run < 1:
        raise InputError(f"--cpus-per-run takes 1 or more, not {cpus_per_run}")
    for option, folder in (("--runs", Path(runs)), ("--out", Path(out))):
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{option} {folder} is a file; give a folder (made if missing)")
    began = time.perf_counter()
    specs = plan_runs(chosen, seeds, runs, overrides)
    training = train_runs(
        specs,
        jobs,
        data_dir,
        device,
        overrides,
        console,
        cpus_per_run=cpus_per_run,
        address=address,
    )
    epoch_seconds = sum(r.get("seconds", 0.0) for s in specs for r in read_metrics(s.folder))

    def wall() -> str:
        return (
            f"Wall time of this `blockmover reproduce`: {_duration(time.perf_counter() - began)} "
            f"(trained or resumed {len(training.trained)} runs, reused {len(training.reused)}, "
            f"failed {len(training.failed)}; Ray tasks of {cpus_per_run} CPU, up to "
            f"{training.at_once} at once); the epochs logged in the run folders took {_duration(epoch_seconds)} summed."
        )

    done: dict[str, list[Run]] = {}
    for spec in specs:
        if is_done(spec) and foreign_config(spec) is None:
            done.setdefault(spec.config, []).append(Run(spec.config, spec.seed, spec.folder))
    paths = build_tables(done, seeds, out, Scorer(data_dir, device), wall)
    for name, path in paths.items():
        console.print(f"wrote {name}: {escape(str(path))}", highlight=False)
    return ReproduceReport(training, paths, time.perf_counter() - began)
