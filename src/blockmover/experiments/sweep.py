"""`blockmover sweep SPACE.yaml`: a hyperparameter search on dev, on Ray Tune.

A space file names a base config and the settings to search:

    base: full                   # a shipped config name, or a YAML path (relative to this file)
    space:
      train.lr: loguniform(1e-4, 3e-3)
      model.dropout: uniform(0.1, 0.4)
      model.cnn_filters: randint(50, 150)      # both ends included
      model.attention: [cnn, dual]             # a list is a choice
    trials: 8
    metric: combined             # combined | source_acc | target_mean | dev_loss (selection.SELECTION)
    max_epochs: 20               # every trial's train.epochs
    grace_epochs: 5              # optional: epochs before ASHA may stop a trial (max_epochs / 4)
    seed: 0                      # optional: the search's seed (every trial trains with seed 0)

Every trial is an ordinary run folder, `RUNS/{space name}-{trial id}`, trained by `train()` with
the sweep's metric as `train.selection`; after each epoch it reports its dev metrics to Tune,
whose ASHA scheduler stops the trials that trail at a rung, while Optuna's TPE proposes the next
trial from the ones so far. The dev split picks everything; the test split is never read. The
results come from the run folders: OUT/trials.md, OUT/trials.json, and OUT/best-trial.yaml, the
best trial's complete config for `train --config` (named after its file: `best` is a shipped
config, so it is not `best.yaml`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from rich.console import Console
from rich.markup import escape

from blockmover.checkpoint import read_metrics, write_text
from blockmover.config import (
    Config,
    Selection,
    config_to_dict,
    load_config,
    shipped_configs,
    valid_keys,
)
from blockmover.constants import METRIC_COLUMNS
from blockmover.errors import BlockmoverError, ConfigError, InputError, Interrupted

KEYS = ("base", "space", "trials", "metric", "max_epochs", "grace_epochs", "seed")
ERROR_FILE = "error.txt"  # in a trial's run folder: the run's own error, when it failed
SWEEP_SET = {
    "name": "the config's name comes from its file",
    "seed": "every trial trains with the base config's seed, so that trials differ by settings",
    "train.epochs": "give max_epochs",
    "train.selection": "give metric",
    "train.threads": "give --cpus-per-run",
}
"""Config keys the sweep sets itself, and why a space may not search them."""

_DISTRIBUTION = re.compile(
    r"^\s*(loguniform|uniform|randint)\s*\(\s*([^,()]+?)\s*,\s*([^,()]+?)\s*\)\s*$"
)


@dataclass(frozen=True)
class Dimension:
    """One searched setting: a dotted config key and its distribution."""

    key: str
    kind: str  # loguniform | uniform | randint | choice
    low: float = 0.0
    high: float = 0.0
    choices: tuple[Any, ...] = ()

    def probes(self) -> list[Any]:
        """The values that must all be valid settings: both ends, or every choice."""
        return list(self.choices) if self.kind == "choice" else [self.low, self.high]

    def describe(self) -> str:
        if self.kind == "choice":
            return json.dumps(list(self.choices))
        return f"{self.kind}({_number(self.low)}, {_number(self.high)})"

    def tune_domain(self) -> Any:
        """Tune's search domain. Choices travel as JSON text (Optuna takes only plain scalars as
        categories; a setting may be a list, e.g. model.cnn_kernel_sizes); randint includes its
        upper end, as the space file says, where Tune's excludes it."""
        from ray import tune

        if self.kind == "loguniform":
            return tune.loguniform(self.low, self.high)
        if self.kind == "uniform":
            return tune.uniform(self.low, self.high)
        if self.kind == "randint":
            return tune.randint(int(self.low), int(self.high) + 1)
        return tune.choice([json.dumps(c) for c in self.choices])

    def value(self, sampled: Any) -> Any:
        """The setting's value from Tune's sample."""
        if self.kind == "choice":
            return json.loads(sampled)
        return int(sampled) if self.kind == "randint" else float(sampled)


def _number(value: float) -> str:
    return f"{value:g}"


@dataclass(frozen=True)
class Sweep:
    """A checked space file."""

    path: Path
    name: str
    base: str  # a shipped config name or an absolute path
    dimensions: tuple[Dimension, ...]
    trials: int
    metric: Selection
    max_epochs: int
    grace_epochs: int
    seed: int = 0

    @property
    def base_name(self) -> str:
        """The base config's name (a path's file stem)."""
        return Path(self.base).stem

    def settings(self, params: dict[str, Any], threads: int = 0) -> list[str]:
        """The `--set` overrides of one trial: its sampled values, then the sweep's own."""
        values = [f"{key}={json.dumps(value)}" for key, value in params.items()]
        return [
            *values,
            f"train.epochs={self.max_epochs}",
            f"train.selection={self.metric.value}",
            f"train.threads={threads}",
        ]

    def config(self, params: dict[str, Any], threads: int = 0) -> Config:
        return load_config(self.base, self.settings(params, threads))


def _integer(value: Any, what: str, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{what} takes a whole number, {low} or more, not {value!r}")
    return value


def _dimension(key: Any, spec: Any, where: str) -> Dimension:
    if not isinstance(key, str) or key not in valid_keys():
        raise ConfigError(
            f"{where}: space: unknown config key {key!r}. Valid keys: {', '.join(valid_keys())}"
        )
    if key in SWEEP_SET:
        raise ConfigError(f"{where}: space: {key} is set by the sweep ({SWEEP_SET[key]})")
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}: space.{key}: an empty list; give the choices")
        return Dimension(key, "choice", choices=tuple(spec))
    match = _DISTRIBUTION.match(spec) if isinstance(spec, str) else None
    if match is None:
        raise ConfigError(
            f"{where}: space.{key}: {spec!r} is not a distribution; give loguniform(a, b), "
            "uniform(a, b), randint(a, b) or a list of choices"
        )
    kind, a, b = match.groups()
    try:
        low, high = (int(a), int(b)) if kind == "randint" else (float(a), float(b))
    except ValueError:
        whole = "whole numbers" if kind == "randint" else "numbers"
        raise ConfigError(f"{where}: space.{key}: {spec!r}: the bounds must be {whole}") from None
    if not (math.isfinite(low) and math.isfinite(high)) or low >= high:
        raise ConfigError(f"{where}: space.{key}: {spec!r}: the first bound must be the lower")
    if kind == "loguniform" and low <= 0:
        raise ConfigError(f"{where}: space.{key}: {spec!r}: loguniform needs bounds above 0")
    return Dimension(key, kind, low, high)


def shipped_sweeps() -> dict[str, Path]:
    """Name -> path of each space file shipped inside the package (`sweeps/*.yaml`)."""
    folder = resources.files("blockmover") / "sweeps"
    return {Path(p.name).stem: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".yaml")}


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a space file (a path, or the name of a shipped one): ConfigError naming
    the file and what is wrong (unknown keys, a distribution that is not one, a setting outside
    the config schema or its range)."""
    if not Path(path).exists() and str(path) in shipped_sweeps():
        path = shipped_sweeps()[str(path)]
    path = Path(path)
    try:
        values = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise InputError(f"cannot read the space file {path} ({err.strerror or err})") from None
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(err).split())})") from None
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: a space file is a mapping with the keys {', '.join(KEYS)}")
    unknown = [k for k in values if k not in KEYS]
    if unknown:
        raise ConfigError(
            f"{path}: unknown key(s) {', '.join(map(str, unknown))}; a space file has "
            f"{', '.join(KEYS)}"
        )
    for required in ("base", "space", "trials"):
        if required not in values:
            raise ConfigError(f"{path}: '{required}' is missing")
    base = values["base"]
    if not isinstance(base, str) or not base.strip():
        raise ConfigError(f"{path}: base takes a config name or a YAML path, not {base!r}")
    if base not in shipped_configs() and (path.parent / base).is_file():
        base = str((path.parent / base).resolve())  # relative to the space file
    try:
        base_cfg = load_config(base)
    except ConfigError as err:
        raise ConfigError(f"{path}: base: {err}") from None
    space = values["space"]
    if not isinstance(space, dict) or not space:
        raise ConfigError(
            f"{path}: space maps config keys to distributions, e.g. 'train.lr: "
            "loguniform(1e-4, 1e-2)'"
        )
    dimensions = tuple(_dimension(k, v, str(path)) for k, v in space.items())
    for dim in dimensions:
        for probe in dim.probes():
            try:
                load_config(base, [f"{dim.key}={json.dumps(probe)}"])
            except ConfigError as err:
                reason = str(err).split(": ", 1)[-1]
                raise ConfigError(
                    f"{path}: space.{dim.key}: {json.dumps(probe)} is not a valid setting "
                    f"({reason})"
                ) from None
    metric = values.get("metric", Selection.COMBINED.value)
    try:
        selection = Selection.parse(metric, "metric")
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    trials = _integer(values["trials"], f"{path}: trials")
    max_epochs = _integer(values.get("max_epochs", base_cfg.train.epochs), f"{path}: max_epochs")
    grace = _integer(values.get("grace_epochs", max(1, max_epochs // 4)), f"{path}: grace_epochs")
    if grace > max_epochs:
        raise ConfigError(f"{path}: grace_epochs ({grace}) is above max_epochs ({max_epochs})")
    seed = _integer(values.get("seed", 0), f"{path}: seed", low=0)
    return Sweep(path, path.stem, base, dimensions, trials, selection, max_epochs, grace, seed)


def with_epochs(sweep: Sweep, max_epochs: int) -> Sweep:
    """The sweep on another epoch budget (for a short check of a space file)."""
    grace = min(sweep.grace_epochs, max_epochs)
    return Sweep(
        sweep.path,
        sweep.name,
        sweep.base,
        sweep.dimensions,
        sweep.trials,
        sweep.metric,
        max_epochs,
        grace,
        sweep.seed,
    )


# ---------------------------------------------------------------------------------------------
# The trial, in a Tune worker


def _trial(
    sampled: dict[str, Any],
    sweep: Sweep,
    runs: str,
    data_dir: str | None,
    device: str,
    threads: int,
) -> None:
    """One trial: train its run folder and report each epoch's dev metrics to Tune. A retried
    trial resumes from the folder (Tune's own checkpoints are not used: the folder is one).

    A run's own error (a BlockmoverError: bad data folder, a folder of another config) is
    written to RUN/error.txt and the trial ends without raising: Tune would retry any raised
    error, and this one would only happen again. Anything else raises, and Tune retries it (a
    lost node, a bug)."""
    from ray import tune

    from blockmover.experiments.cluster import wait_for_lock
    from blockmover.train import train

    params = _params(sweep, sampled)
    folder = Path(runs) / f"{sweep.name}-{tune.get_context().get_trial_id()}"

    def report(row: dict[str, Any]) -> None:
        dev = {k.removeprefix("dev_"): v for k, v in row.items() if k.startswith("dev_")}
        tune.report({"score": row["selection"], "epochs": row["epoch"] + 1, **dev})

    error = folder / ERROR_FILE
    error.unlink(missing_ok=True)
    wait_for_lock(folder)
    try:
        train(sweep.config(params, threads), folder, data_dir, device, False, on_epoch=report)
    except BlockmoverError as err:
        folder.mkdir(parents=True, exist_ok=True)
        write_text(error, f"{err}\n")


def _trial_dirname(trial: Any) -> str:
    """Tune's folder of a trial: its id, as in the run folder's name."""
    return str(trial.trial_id)


def _params(sweep: Sweep, sampled: dict[str, Any]) -> dict[str, Any]:
    return {d.key: d.value(sampled[d.key]) for d in sweep.dimensions if d.key in sampled}


# ---------------------------------------------------------------------------------------------
# The driver


@dataclass
class TrialRecord:
    """One trial as the run folder and Tune saw it."""

    trial: str
    folder: Path
    params: dict[str, Any]
    status: str = "pending"  # finished | stopped early | error | pending | interrupted
    error: str | None = None
    epochs: int = 0
    best_epoch: int | None = None
    score: float | None = None
    dev: dict[str, float] = field(default_factory=dict)

    def read_folder(self, max_epochs: int) -> None:
        """Epochs, best epoch and its dev metrics from the run folder's metrics log."""
        try:
            rows = read_metrics(self.folder)
        except BlockmoverError as err:
            rows, self.status, self.error = [], "error", str(err)
        error = self.folder / ERROR_FILE
        if error.is_file():
            self.status, self.error = "error", error.read_text(errors="replace").strip()
        self.epochs = len(rows)
        best = [r for r in rows if r.get("best")]
        if best:
            row = best[-1]  # train marks each new best; the last one is the run's
            self.best_epoch, self.score = int(row["epoch"]), float(row["selection"])
            self.dev = {k.removeprefix("dev_"): v for k, v in row.items() if k.startswith("dev_")}
        if self.status != "error":
            self.status = "finished" if self.epochs >= max_epochs else "stopped early"

    def to_dict(self) -> dict[str, Any]:
        return {
            "trial": self.trial,
            "folder": str(self.folder),
            "params": self.params,
            "status": self.status,
            "error": self.error,
            "epochs": self.epochs,
            "best_epoch": self.best_epoch,
            "score": self.score,
            "dev": self.dev,
        }


@dataclass
class SweepReport:
    """What `sweep` did and wrote."""

    trials: list[TrialRecord]
    best: TrialRecord | None
    paths: dict[str, Path]

    @property
    def failed(self) -> list[TrialRecord]:
        return [t for t in self.trials if t.status == "error"]


def _callback(console: Console, sweep: Sweep, runs: Path, records: dict[str, TrialRecord]) -> Any:
    """A Tune callback: one line per trial start, epoch result, end and error, on `console`
    (Tune's own reporter is switched off: its tables go to stdout). It records each trial in
    `records`. Tune pickles its callbacks with the experiment state; this one pickles empty
    (a console holds locks), as only the driver's own copy is ever called."""
    from ray import tune

    class Lines(tune.Callback):
        def __init__(
            self, console: Console, sweep: Sweep, runs: Path, records: dict[str, TrialRecord]
        ) -> None:
            self.console, self.sweep, self.runs, self.records = console, sweep, runs, records

        def __getstate__(self) -> dict[str, Any]:
            return {}

        def say(self, text: str) -> None:
            self.console.print(text, highlight=False, soft_wrap=True)

        def _record(self, trial: Any) -> TrialRecord:
            if trial.trial_id not in self.records:
                self.records[trial.trial_id] = TrialRecord(
                    trial.trial_id,
                    self.runs / f"{self.sweep.name}-{trial.trial_id}",
                    _params(self.sweep, trial.config),
                )
            return self.records[trial.trial_id]

        def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            record = self._record(trial)
            shown = ", ".join(f"{k}={_cell(v)}" for k, v in record.params.items())
            self.say(f"trial {trial.trial_id} started: {escape(shown)}")

        def on_trial_result(
            self, iteration: int, trials: list, trial: Any, result: dict, **info: Any
        ) -> None:
            self.say(
                f"trial {trial.trial_id} epoch {result['epochs']}/{self.sweep.max_epochs}: "
                f"{self.sweep.metric.value} score {result['score']:.3f} (dev source acc "
                f"{result['source_acc']:.3f}, target mean {result['target_mean']:.2f})"
            )

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            record = self._record(trial)
            record.read_folder(self.sweep.max_epochs)
            if record.status == "error":
                self.say(
                    f"[bold red]trial {trial.trial_id} failed:[/] {escape(record.error or '?')}"
                )
                return
            best = "no best epoch" if record.score is None else f"best score {record.score:.3f}"
            self.say(f"trial {trial.trial_id} {record.status} after {record.epochs} epochs, {best}")

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            record = self._record(trial)
            record.status = "error"
            record.error = _trial_error(trial)
            self.say(f"[bold red]trial {trial.trial_id} failed:[/] {escape(record.error)}")

    return Lines(console, sweep, runs, records)  # not a closure: Tune pickles the class


def _trial_error(trial: Any) -> str:
    """The error of a failed trial in a line: the run's own message where Tune kept it."""
    for attribute in ("error_file", "error_msg"):
        value = getattr(trial, attribute, None)
        if isinstance(value, str) and value:
            text = Path(value).read_text(errors="replace") if Path(value).is_file() else value
            lines = [line for line in text.strip().splitlines() if line.strip()]
            return lines[-1].removeprefix("blockmover.errors.") if lines else "failed"
    return "failed (see the Tune trial folder under OUT/tune)"


def sweep(
    space: str | Path,
    out: str | Path | None = None,
    runs: str | Path = "runs",
    jobs: int | None = None,
    cpus_per_run: int = 1,
    address: str | None = None,
    data_dir: str | Path | None = None,
    device: str = "cpu",
    max_epochs: int | None = None,
    console: Console | None = None,
) -> SweepReport:
    """Run the search of a space file and write OUT/trials.md, trials.json, best-trial.yaml.

    `max_epochs` replaces the file's budget (a short check of a space). Out defaults to
    `sweeps/{space name}`.
    """
    from blockmover.experiments.cluster import check_address, check_shared, ray_session

    console = console or Console(stderr=True)
    spec = load_sweep(space)
    if max_epochs is not None:
        spec = with_epochs(spec, _integer(max_epochs, "--max-epochs"))
    if jobs is not None and jobs < 1:
        raise InputError(f"--jobs takes 1 or more, not {jobs}")
    if cpus_per_run < 1:
        raise InputError(f"--cpus-per-run takes 1 or more, not {cpus_per_run}")
    out_dir = Path(out) if out is not None else Path("sweeps") / spec.name
    for option, folder in (("--runs", Path(runs)), ("--out", out_dir)):
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{option} {folder} is a file; give a folder (made if missing)")
    check_address(address)
    runs_dir, out_dir = Path(runs).resolve(), out_dir.resolve()
    runs_dir.mkdir(parents=True, exist_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    from blockmover.download import ENV_DATA

    data = data_dir or os.environ.get(ENV_DATA) or None
    data = str(Path(data).resolve()) if data else None
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # Tune's own tables would go to stdout
    os.environ.setdefault("TUNE_DISABLE_SIGINT_HANDLER", "1")  # `_tune_stops_on_signals` asks
    logging.getLogger("ray.tune").setLevel(logging.CRITICAL)  # its tracebacks: we say it once
    logging.getLogger("optuna").setLevel(logging.WARNING)
    records: dict[str, TrialRecord] = {}
    with ray_session(address) as ray:
        if address:
            check_shared(ray, [runs_dir, out_dir])
        from ray import tune
        from ray.tune.schedulers import ASHAScheduler
        from ray.tune.search.optuna import OptunaSearch

        trainable = tune.with_resources(
            tune.with_parameters(
                _trial,
                sweep=spec,
                runs=str(runs_dir),
                data_dir=data,
                device=device,
                threads=cpus_per_run,
            ),
            {"cpu": cpus_per_run, "gpu": 1 if device.startswith("cuda") else 0},
        )
        tuner = tune.Tuner(
            trainable,
            param_space={d.key: d.tune_domain() for d in spec.dimensions},
            tune_config=tune.TuneConfig(
                metric="score",
                mode="min",  # every selection score is lower-is-better (selection.SELECTION)
                search_alg=OptunaSearch(seed=spec.seed),
                scheduler=ASHAScheduler(
                    time_attr="epochs",  # the run's own count: a resumed trial keeps it
                    max_t=spec.max_epochs,
                    grace_period=spec.grace_epochs,
                    reduction_factor=2,
                ),
                num_samples=spec.trials,
                max_concurrent_trials=jobs,
                trial_dirname_creator=_trial_dirname,
            ),
            run_config=tune.RunConfig(
                name=spec.name,
                storage_path=str(out_dir / "tune"),
                verbose=0,
                callbacks=[_callback(console, spec, runs_dir, records)],
                failure_config=tune.FailureConfig(max_failures=2),  # a lost node: retried
            ),
        )
        with _tune_stops_on_signals() as caught:
            tuner.fit()
    for record in records.values():
        ended = record.status != "pending"  # Tune called on_trial_complete or on_trial_error
        record.read_folder(spec.max_epochs)
        if caught and not ended:
            record.status = "interrupted"
    ranked = sorted(
        records.values(), key=lambda r: (r.score is None, r.score if r.score is not None else 0)
    )
    best = next((r for r in ranked if r.score is not None), None)
    paths = write_results(spec, ranked, best, out_dir, cpus_per_run)
    for name, path in paths.items():
        console.print(f"wrote {name}: {escape(str(path))}", highlight=False)
    if caught:
        cut = sum(r.status == "interrupted" for r in ranked)
        raise Interrupted(
            caught[0],
            f"{len(ranked) - cut} of {spec.trials} trials ended, {cut} stopped with their run "
            f"folders whole ({paths['trials.md']} lists them); the same command "
            "starts a new search, and `blockmover train --config RUN/config.yaml --out RUN` "
            "finishes a stopped trial",
        )
    return SweepReport(ranked, best, paths)


@contextlib.contextmanager
def _tune_stops_on_signals() -> Iterator[list[int]]:
    """SIGINT and SIGTERM during `tuner.fit()` ask Tune to stop as on its own Ctrl-C (through
    its SIGUSR1 handler): it stops the trials, whose run folders are whole, and returns; the
    signal is then in the list yielded. A second signal, or one before Tune listens, raises
    `Interrupted` at once."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return

    def stop(signum: int, frame: Any) -> None:
        tune_stop = signal.getsignal(signal.SIGUSR1)
        if caught or not callable(tune_stop):
            raise Interrupted(signum)
        caught.append(signum)
        tune_stop(signal.SIGUSR1, frame)

    signals = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)
    previous = {s: signal.getsignal(s) for s in signals}
    signal.signal(signal.SIGUSR1, signal.SIG_DFL)  # Tune's, once it runs: none from a past fit
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    try:
        yield caught
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)


def write_results(
    spec: Sweep, ranked: list[TrialRecord], best: TrialRecord | None, out: Path, threads: int
) -> dict[str, Path]:
    """OUT/trials.json, OUT/trials.md and (when a trial has a best epoch) OUT/best-trial.yaml."""
    paths = {"trials.json": out / "trials.json", "trials.md": out / "trials.md"}
    summary = {
        "space": str(spec.path),
        "base": spec.base,
        "metric": spec.metric.value,
        "max_epochs": spec.max_epochs,
        "grace_epochs": spec.grace_epochs,
        "trials_asked": spec.trials,
        "dimensions": {d.key: d.describe() for d in spec.dimensions},
        "best": best.trial if best else None,
        "trials": [r.to_dict() for r in ranked],
    }
    write_text(paths["trials.json"], json.dumps(summary, indent=2) + "\n")
    write_text(paths["trials.md"], _markdown(spec, ranked, best))
    if best is not None:
        paths["best-trial.yaml"] = out / "best-trial.yaml"
        write_text(paths["best-trial.yaml"], best_config_yaml(spec, best, threads))
    return paths


def _markdown(spec: Sweep, ranked: list[TrialRecord], best: TrialRecord | None) -> str:
    keys = [d.key for d in spec.dimensions]
    head = ["trial", *keys, "status", "epochs", "best epoch", spec.metric.value, *METRIC_COLUMNS]
    lines = [
        f"# Sweep {spec.name}: {len(ranked)} trials of {spec.base_name}, on dev",
        "",
        f"Space: `{spec.path}`. Search: Optuna TPE (seed {spec.seed}), ASHA early stopping "
        f"(grace {spec.grace_epochs} epochs, halving), at most {spec.max_epochs} epochs a trial. "
        f"Ranked by the best epoch's `{spec.metric.value}` score on dev (lower is better; "
        "`selection.SELECTION`). Distances in block lengths; source acc a fraction.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in ranked:
        cells = [
            r.trial + (" (best)" if best is r else ""),
            *(_cell(r.params.get(k)) for k in keys),
            r.status + (f": {r.error}" if r.error else ""),
            str(r.epochs),
            "–" if r.best_epoch is None else str(r.best_epoch),
            "–" if r.score is None else f"{r.score:.3f}",
            *(_cell(r.dev.get(c)) for c in METRIC_COLUMNS),
        ]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    if best is not None:
        lines += [
            "",
            f"Best trial: {best.trial}, its run folder `{best.folder}`; its config: "
            "`best-trial.yaml` (`blockmover train --config best-trial.yaml --out RUN`).",
        ]
    return "\n".join(lines) + "\n"


def _cell(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.4g}"
    return json.dumps(value) if isinstance(value, list) else str(value)


def best_config_yaml(spec: Sweep, best: TrialRecord, threads: int = 0) -> str:
    """The best trial's whole config as a config file. No `name`: a config is named after its
    file (this one `best-trial`). `train.threads` stays the trial's: another thread count can
    change the numbers (measured on a full-8 trial: 1 thread and torch's default 2 differ from
    the first epoch on), and the file is to train the trial again."""
    cfg = spec.config(best.params, threads)
    values = config_to_dict(cfg)
    values.pop("name")
    header = [
        f"# The best trial of the sweep {spec.path.name}: {best.trial} ({best.folder}),",
        f"# {spec.metric.value} score {best.score:.4f} on dev at epoch {best.best_epoch}"
        f" of {spec.max_epochs}. Searched: "
        + ", ".join(f"{k}={_cell(v)}" for k, v in best.params.items())
        + ".",
        "# Train it with: blockmover train --config best-trial.yaml --out RUN",
    ]
    return "\n".join(header) + "\n" + yaml.safe_dump(values, sort_keys=False)
