"""The `blockmover` command line. Every command has `--help`.

Errors a user can fix (bad data folder, unknown config key, missing run: every
`blockmover.errors.BlockmoverError`) end the command with one line `error: ...` on stderr and
exit code 2, never a traceback; anything else is a bug and keeps its traceback. Progress goes
to stderr; results and JSON go to stdout.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

import blockmover
from blockmover.config import choices_help
from blockmover.constants import METRIC_COLUMNS, format_metric
from blockmover.errors import BlockmoverError, DataError, InputError, Interrupted
from blockmover.experiments.paper import published
from blockmover.files import STDOUT, is_stdout

if TYPE_CHECKING:
    from rich.console import Console

    from blockmover.api import BlockMover


class _Screen:
    """Standard output or standard error as a rich Console, made on its first use: rich's
    import (about 30 ms) stays out of the commands that print nothing through it, such as
    `predict --world`. The Console is made as it was at import: `Console()` or
    `Console(stderr=True)`."""

    def __init__(self, stderr: bool = False) -> None:
        self.stderr = stderr

    @functools.cached_property
    def console(self) -> Console:
        from rich.console import Console

        return Console(stderr=self.stderr)

    def print(self, *objects: object, **options: Any) -> None:
        self.console.print(*objects, **options)


def escape(markup: str) -> str:
    """`rich.markup.escape`: the user's text (paths, values) is never read as markup."""
    from rich.markup import escape as rich_escape

    return rich_escape(markup)


app = typer.Typer(
    help="Understand spatial block-moving instructions: which block to move, and where "
    "(Tan & Bansal, AAAI 2018, on the Bisk et al. 2016 blank blocks data).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out = _Screen()
err = _Screen(stderr=True)

DataDir = Annotated[
    Path | None,
    typer.Option(
        "--data-dir",
        help="Folder with the Bisk 2016 *.json.gz files "
        "(default: $BLOCKMOVER_DATA, else a per-user cache filled by a verified download)",
    ),
]
Device = Annotated[
    str | None, typer.Option("--device", help="cpu or cuda (default: cuda if available)")
]
SPLIT_HELP = "train, dev or test (heldout: a k-fold run's held-out train scenes)."
Split = Annotated[str, typer.Option("--split", help=SPLIT_HELP)]
Dataset = Annotated[
    str,
    typer.Option(
        "--dataset",
        help="Which half of the Bisk 2016 data the split is of: blank (the paper's, 10 blank "
        "blocks) or labeled (8-20 digit or logo blocks; its single-block moves).",
    ),
]
Readout = Annotated[
    str | None,
    typer.Option(
        "--readout",
        help="How the target is read: expectation (E[R] + mu_o), most-probable (the most "
        "probable reference + mu_o) or grid (E[R] + mu_o snapped to the lattice of 1/6 m that "
        "the labeled data's targets lie on). Default: each run's own (its loss.readout).",
    ),
]
MirrorAverageOption = Annotated[
    str | None,
    typer.Option(
        "--mirror-average",
        help="How each world is read: none (as given, once: the faster), every (as given and "
        "mirrored left to right, the two readings averaged) or sides (both ways for the target; "
        "for the source only where the sentence names a side). Default: each run's own (its "
        "model.mirror_average; the shipped best reads sides).",
    ),
]
RunDirs = Annotated[
    list[Path] | None,
    typer.Argument(
        help="Run folder(s); several mean their ensemble. None: the `best` weights shipped "
        "with blockmover."
    ),
]


def _user_errors(command):
    """Turn the errors a user can fix into one clear line and exit code 2; SIGINT and SIGTERM
    into one line saying what finished and exit code 130 or 143; a reader that closed the pipe
    of standard output into a quiet exit 141 (as a tool killed by SIGPIPE)."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        received = []  # the signals this command received
        try:
            with _signals_interrupt(received):
                return command(*args, **kwargs)
        except BrokenPipeError:
            _quiet_stdout()
            raise typer.Exit(128 + signal.SIGPIPE) from None
        except (BlockmoverError, FileNotFoundError) as e:
            message = str(e)
            if isinstance(e, DataError) and "--data-dir" not in message:
                message += " (give the data folder with --data-dir DIR)"
            # The message holds the user's text (paths, values): never read it as markup.
            err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None
        except KeyboardInterrupt as e:
            # Ray re-raises a signal's exception as a bare KeyboardInterrupt: `received` knows.
            signum = e.signum if isinstance(e, Interrupted) else None
            signum = signum or (received[-1] if received else signal.SIGINT)
            note = e.note if isinstance(e, Interrupted) else ""
            note = note or "run the same command again to resume where it stopped"
            err.print(f"stopped by {signal.Signals(signum).name}: {escape(note)}", soft_wrap=True)
            raise typer.Exit(128 + signum) from None

    return wrapper


@contextlib.contextmanager
def _signals_interrupt(received: list[int]) -> Iterator[None]:
    """SIGTERM (and SIGINT) raise `Interrupted` in the main thread for the block, so that a
    stopped command unwinds as on Ctrl-C: temporary files are removed, Ray tasks cancelled,
    the run folder's lock released, and the command says where it stopped. Each signal is
    appended to `received`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        received.append(signum)
        raise Interrupted(signum)

    previous = {s: signal.signal(s, interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _quiet_stdout() -> None:
    """Point standard output at /dev/null, so that the interpreter's last flush of a closed
    pipe raises nothing more."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


@contextlib.contextmanager
def heavy_imports() -> Iterator[None]:
    """For a command's imports of torch and the modules built on it: Python's cyclic garbage
    collector is off during the block; after it, everything alive is frozen (`gc.freeze`) and
    the collector is back on as it was (on, unless the caller had turned it off).

    Importing torch makes about 150,000 objects the collector tracks, and the collections their
    making triggers traverse them again and again; at exit the interpreter's last collections
    traverse them once more. Together that was 0.4-0.7 s of a 2.4 s `blockmover predict`.
    Frozen objects (modules, classes, functions: alive until the process ends anyway) sit in a
    permanent generation that no later collection, nor the one at exit, traverses. The
    collector runs as before during the command itself: training and serving collect as they
    always did."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
        gc.freeze()
    finally:
        if was_enabled:
            gc.enable()


def _world_mover(
    run_dirs: list[Path] | None,
    device: str | None,
    labels: object,
    readout: str | None = None,
    mirror_average: str | None = None,
) -> BlockMover:
    """A BlockMover for one world: of the run folder(s) given, or of the weights shipped for
    its kind (`labeled` when its blocks carry labels, else `best`), the other never loaded."""
    with heavy_imports():
        from blockmover.api import BlockMover
        from blockmover.evaluate import load_runs

    dataset = "blank" if labels is None else "labeled"
    members = load_runs(run_dirs or [], _device(device), dataset, mirror_average)
    return BlockMover(members, readout=readout)


def _device(device: str | None) -> str:
    import torch

    if device is None:
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise InputError(f"--device takes cpu or cuda, not '{device}'")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(
            "--device cuda asked for, but torch sees no CUDA device here; use --device cpu"
        )
    return device


def _version(value: bool) -> None:
    if value:
        with heavy_imports():
            import torch

        typer.echo(f"blockmover {blockmover.__version__} (torch {torch.__version__})")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """blockmover command line."""


@app.command()
@_user_errors
def configs() -> None:
    """List the shipped configs (give a name, or a YAML path, to `train --config`)."""
    from rich.table import Table

    from blockmover.config import shipped_configs

    table = Table("name", "what differs from the paper's full model")
    for name, path in sorted(shipped_configs().items()):
        first = path.read_text().splitlines()[0].lstrip("# ").strip()
        table.add_row(name, first)
    out.print(table)


@app.command()
@_user_errors
def train(
    out_dir: Annotated[Path, typer.Option("--out", help="Run folder to create (or resume).")],
    config: Annotated[
        str, typer.Option("--config", help="Shipped config name or YAML path.")
    ] = "full",
    seed: Annotated[int, typer.Option("--seed", help="Random seed.")] = 0,
    overrides: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="Override, e.g. train.epochs=10 (repeatable; an unknown key lists the valid "
            f"ones). The choices: {choices_help()}.",
        ),
    ] = None,
    data_dir: DataDir = None,
    device: Device = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """Train a model into a run folder, choosing the epoch on dev.

    Interrupted and run again with the same --out, it resumes from the last finished epoch.
    """
    from blockmover.config import load_config

    with heavy_imports():
        from blockmover.train import train as run_training

    cfg = load_config(config, [*(overrides or []), f"seed={seed}"])
    run = run_training(cfg, out_dir, data_dir, _device(device), progress=not quiet)
    from blockmover.checkpoint import read_metrics

    rows = read_metrics(run)
    best = min((r for r in rows if r["best"]), key=lambda r: r["selection"], default=None)
    epochs = rows[-1].get("best_parts") if rows else None  # train.part_selection: separate
    if epochs and min(epochs.values()) >= 0:
        source, target = rows[epochs["source"]], rows[epochs["target"]]
        err.print(
            f"best epochs: source {epochs['source']} (dev source acc "
            f"{source['dev_source_acc']:.3f}), target {epochs['target']} (target mean "
            f"{target['dev_target_mean']:.2f} blocks) -> {escape(str(run))}"
        )
    elif best:
        err.print(
            f"best epoch {best['epoch']}: dev source acc {best['dev_source_acc']:.3f}, "
            f"target mean {best['dev_target_mean']:.2f} blocks -> {escape(str(run))}"
        )


@app.command("predict")
@_user_errors
def predict_command(
    run_dirs: RunDirs = None,
    split: Annotated[str | None, typer.Option("--split", help=SPLIT_HELP)] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output", help=f"JSONL file to write (with --split); {STDOUT} for standard output."
        ),
    ] = None,
    world: Annotated[
        Path | None,
        typer.Option(
            "--world",
            help='JSON file: a list of blocks [x, y, z] in metres, or {"blocks": [...], '
            '"labels": [...]} for labeled blocks.',
        ),
    ] = None,
    scene: Annotated[
        Path | None,
        typer.Option("--scene", help="A scene file (JSON or .json.gz lines) to take a world from."),
    ] = None,
    state: Annotated[
        int, typer.Option("--state", help="With --scene: which state of the scene.")
    ] = 0,
    instruction: Annotated[
        str | None,
        typer.Option("--instruction", help="The instruction; '-' reads one per line from stdin."),
    ] = None,
    dataset: Dataset = "blank",
    readout: Readout = None,
    mirror_average: MirrorAverageOption = None,
    data_dir: DataDir = None,
    device: Device = None,
) -> None:
    """Predict a split into a JSONL file, or one world + instruction(s) as JSON lines.

    Each prediction has the raw `target` and, beside it, `placed_target`: the nearest pose a
    block can occupy (on the table or on a block, overlapping nothing).
    """
    with heavy_imports():
        from blockmover.evaluate import evaluate_members, load_runs, prediction_rows, write_jsonl
        from blockmover.predict import mirror_average_choice, readout_choice

    _check_dataset(dataset)
    readout_choice(readout)  # a typo fails before anything is loaded
    mirror_average_choice(mirror_average)
    if split is not None:
        if output is None:
            raise InputError(f"--split needs --output FILE.jsonl (or {STDOUT}: standard output)")
        members = load_runs(run_dirs or [], _device(device), dataset, mirror_average)
        result = evaluate_members(members, split, data_dir, dataset=dataset, readout=readout)
        write_jsonl(output, prediction_rows(result))
        where = "standard output" if is_stdout(output) else escape(str(output))
        err.print(f"wrote {len(result.examples)} predictions to {where}")
        return
    if instruction is None:
        sentence = next((str(d) for d in run_dirs or [] if " " in str(d) and not d.exists()), None)
        if sentence is not None:  # `predict --world W "move ..."`: the sentence taken as a run
            raise InputError(
                f"{sentence!r} is not a run folder: give the sentence with --instruction, "
                f"e.g. blockmover predict --world W --instruction {sentence!r}"
            )
        raise InputError("give --split S --output FILE, or --world/--scene with --instruction")
    with heavy_imports():
        from blockmover.worlds import read_labeled_world

    # The user's inputs are checked before any weights are loaded: a typo fails at once.
    blocks, labels = read_labeled_world(world, scene, state)
    texts = _read_instructions(instruction)
    mover = _world_mover(run_dirs, device, labels, readout, mirror_average)
    for answer in mover.predict_many([blocks] * len(texts), texts, [labels] * len(texts)):
        typer.echo(json.dumps(answer.to_dict()))


def _check_dataset(dataset: str) -> None:
    from blockmover.data import DATASETS

    if dataset not in DATASETS:
        raise InputError(f"--dataset cannot be '{dataset}': use one of {', '.join(DATASETS)}")


def _read_instructions(instruction: str) -> list[str]:
    """`--instruction TEXT`, or with '-' one instruction per non-blank line of stdin."""
    if instruction != "-":
        if not instruction.strip():
            raise InputError(
                "--instruction is empty: type what to do, e.g. 'move the left block up'"
            )
        return [instruction]
    try:
        text = sys.stdin.read()
    except UnicodeDecodeError:
        raise InputError("--instruction -: stdin is not UTF-8 text") from None
    texts = [line for line in text.splitlines() if line.strip()]
    if not texts:
        raise InputError(
            "--instruction - read no instruction: stdin was empty or blank; "
            "give one instruction per line, e.g. echo 'move the left block up' | blockmover predict ..."
        )
    return texts


@app.command()
@_user_errors
def evaluate(
    run_dirs: RunDirs = None,
    split: Split = "dev",
    errors: Annotated[
        Path | None,
        typer.Option(
            "--errors",
            help=f"Also write per-example predictions and errors (JSONL); {STDOUT}: to standard "
            "output, before the JSON line (the table then goes to stderr).",
        ),
    ] = None,
    bootstrap: Annotated[
        int | None,
        typer.Option(
            "--bootstrap",
            help="Also a 95% interval of source acc and target mean from N resamples of the "
            "split's moves (the 9 instructions of a move go together).",
        ),
    ] = None,
    dataset: Dataset = "blank",
    readout: Readout = None,
    mirror_average: MirrorAverageOption = None,
    data_dir: DataDir = None,
    device: Device = None,
) -> None:
    """Score run(s) on a split: a table, then one JSON line of the paper's five metrics.

    The five are on the raw target, as in the paper; the placed target's distance
    (placed_target_mean, placed_target_median) and how often raw and placed targets can be
    occupied (target_occupiable, placed_target_occupiable) follow them.
    """
    with heavy_imports():
        from blockmover.evaluate import evaluate_members, load_runs, prediction_rows, write_jsonl
        from blockmover.predict import readout_choice

    _check_dataset(dataset)
    if bootstrap is not None and bootstrap < 1:
        raise InputError("--bootstrap takes a number of resamples, at least 1")
    readout_choice(readout)
    members = load_runs(run_dirs or [], _device(device), dataset, mirror_average)
    run_dirs = [m.run_dir for m in members]
    result = evaluate_members(members, split, data_dir, dataset=dataset, readout=readout)
    if errors:
        write_jsonl(errors, prediction_rows(result))
    screen = err if is_stdout(errors) else out  # standard output stays JSON lines only
    intervals = {}
    if bootstrap:
        from blockmover.metrics import bootstrap_moves

        moves = [(ex.scene, ex.start) for ex in result.examples]
        intervals = bootstrap_moves(result.errors, moves, resamples=bootstrap)
    m = result.metrics
    label = Path(run_dirs[0]).name if len(run_dirs) == 1 else f"ensemble of {len(run_dirs)}"
    label = escape(label)
    title = (
        f"{escape(split)} split{'' if dataset == 'blank' else ' of the labeled data'}, "
        f"{len(result.examples)} instructions (distances in block lengths)"
    )
    from rich.table import Table

    table = Table("", *(c.replace("_", " ") for c in METRIC_COLUMNS), title=title)
    table.add_row(label, *_cells(m))
    name = members[0].config.name + ("-ensemble" if len(members) > 1 else "")
    paper = published(name, split) if dataset == "blank" else None
    if paper:
        table.add_row("paper", *_cells(paper), style="dim")
    screen.print(table)
    screen.print(
        "placed target (the nearest pose a block can occupy): median "
        f"{format_metric('target_median', m['placed_target_median'])}, mean "
        f"{format_metric('target_mean', m['placed_target_mean'])}; can be occupied: raw "
        f"{_percent(m['target_occupiable'])}, placed {_percent(m['placed_target_occupiable'])}"
        + (f" (read-out {escape(readout)})" if readout else ""),
        highlight=False,
    )
    if intervals:
        acc, tgt = intervals["source_acc"], intervals["target_mean"]
        screen.print(
            f"95% bootstrap interval over {len(set(moves))} moves ({bootstrap} resamples): "
            f"source acc {100 * acc[0]:.1f}-{100 * acc[1]:.1f}%, "
            f"target mean {tgt[0]:.2f}-{tgt[1]:.2f}",
            highlight=False,
        )
    ci = {f"{k}_ci95": list(v) for k, v in intervals.items()}
    typer.echo(
        json.dumps(
            {
                **m,
                **ci,
                "split": split,
                "dataset": dataset,
                "n": len(result.examples),
                "readout": readout,  # None: each run's own
                "mirror_average": mirror_average,  # None: each run's own
                "runs": [str(d) for d in run_dirs],
            }
        )
    )


@app.command()
@_user_errors
def probe(
    run_dirs: RunDirs = None,
    file: Annotated[
        Path | None,
        typer.Option("--file", help="A probe JSONL file (default: the probe set shipped)."),
    ] = None,
    paraphrased: Annotated[
        bool,
        typer.Option(
            "--paraphrased",
            help="The shipped paraphrased probe set instead: the same questions in phrasings "
            "that no training grammar holds.",
        ),
    ] = False,
    careful: Annotated[
        bool,
        typer.Option(
            "--careful",
            help="The careful probe set instead: stack tops, corners, the fourth block from an "
            "edge, blocks named through a neighbour, one and two spaces on every side "
            "(with --paraphrased, the same kinds in phrasings no training grammar holds).",
        ),
    ] = False,
    mirror_average: MirrorAverageOption = None,
    device: Device = None,
) -> None:
    """Score run(s) on the probe set: templated instructions with answers from the geometry.

    The shipped probes are built from train and dev worlds only (`python -m blockmover.probes`
    rebuilds them); prints a table per split, then one JSON line.
    """
    with heavy_imports():
        from blockmover import probes as shipped
        from blockmover.api import BlockMover
        from blockmover.evaluate import load_runs
        from blockmover.probes import read_probes, score_probes

    if file is not None and (paraphrased or careful):
        raise InputError("give --file or --paraphrased / --careful, not both")
    path = (
        file
        or {
            (False, False): shipped.SHIPPED,
            (True, False): shipped.PARAPHRASED_FILE,
            (False, True): shipped.CAREFUL_FILE,
            (True, True): shipped.CAREFUL_PARAPHRASED_FILE,
        }[paraphrased, careful]
    )
    try:
        probes = read_probes(path)
    except (OSError, ValueError, TypeError) as e:
        raise InputError(f"{path}: not a probe file ({e})") from None
    mover = BlockMover(load_runs(run_dirs or [], _device(device), mirror_average=mirror_average))
    scores = {}
    for split in sorted({p.split for p in probes}):
        scores[split] = score_probes([p for p in probes if p.split == split], mover.predict_many)
    from rich.table import Table

    table = Table(
        "split", "probes", "source acc", "target mean", title=f"probe set {escape(path.name)}"
    )
    for split, sc in scores.items():
        table.add_row(
            split, str(sc["n"]), f"{100 * sc['source_acc']:.1f}%", f"{sc['target_mean']:.2f}"
        )
    out.print(table)
    typer.echo(json.dumps({"file": str(path), **scores}))


Address = Annotated[
    str | None,
    typer.Option(
        "--address",
        help="Join a running Ray cluster: 'auto' (the one started on this machine with `ray "
        "start`) or HOST:PORT of its head. Then --runs (and --out) must be a path every node "
        "sees, on a shared filesystem with POSIX locks; it is checked before training. Without "
        "--address, Ray is started here for the command, with this machine's cores.",
    ),
]
Jobs = Annotated[
    int | None,
    typer.Option(
        "--jobs", help="Runs training at once, at most (default: as many as the CPUs hold)."
    ),
]
CpusPerRun = Annotated[
    int,
    typer.Option(
        "--cpus-per-run",
        help="CPUs reserved by each run, and its torch threads (train.threads).",
    ),
]
Overrides = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="Override for every run, e.g. train.epochs=2 (repeatable; as `train --set`).",
    ),
]


@app.command("reproduce")
@_user_errors
def reproduce_command(
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds 0..N-1 of every config.")] = 8,
    out_dir: Annotated[
        Path, typer.Option("--out", help="Folder for table1.md, table2.md, results.json.")
    ] = Path("results"),
    runs_dir: Annotated[
        Path, typer.Option("--runs", help="Folder of the run folders ({config}-{seed}).")
    ] = Path("runs"),
    jobs: Jobs = None,
    cpus_per_run: CpusPerRun = 1,
    configs: Annotated[
        str | None,
        typer.Option(
            "--configs",
            help="Comma list of the configs to train and tabulate, e.g. full,sampling "
            "(default: the nine paper configs); `best` adds our beyond-the-paper rows.",
        ),
    ] = None,
    overrides: Overrides = None,
    address: Address = None,
    data_dir: DataDir = None,
    device: Device = None,
) -> None:
    """Reproduce the paper's Tables 1 (dev) and 2 (test): train, score, tabulate.

    Trains every table config (full, sampling, dual, last-hidden,
    position-only, non-joint, sampling-vanilla; bisk-ffn and bisk-rnn when
    shipped) for seeds 0..N-1 into RUNS/CONFIG-SEED, each run one Ray task
    (one CPU and one torch thread unless --cpus-per-run), --jobs runs at
    once, on this machine or on a cluster (--address). Finished runs are
    reused and unfinished ones resume: stopped with Ctrl-C and run again, it
    loses only the epochs in progress; a run whose worker or node dies is
    retried from its folder. Then writes OUT/table1.md, table2.md and
    results.json from the run folders: mean ± std over seeds, the ensembles,
    the paper's numbers and 95% bootstrap intervals over moves.

    Time: each run takes minutes on one core, so --seeds 8 (72 runs) takes
    hours on a small machine (docs/results.md has a measured one).
    With every run trained it only scores them.

    `--configs best` trains our `best` config (docs/best.md) and
    adds its rows to both tables: its seeds, and on test its 8-ensemble.
    """
    with heavy_imports():
        from blockmover.experiments.runner import reproduce

    chosen = [c.strip() for c in configs.split(",") if c.strip()] if configs else None
    report = reproduce(
        seeds=seeds,
        out=out_dir,
        runs=runs_dir,
        jobs=jobs,
        data_dir=data_dir,
        configs=chosen,
        device=_device(device),
        overrides=overrides or [],
        console=err.console,
        cpus_per_run=cpus_per_run,
        address=address,
    )
    if report.failed:
        for name, why in report.failed.items():
            err.print(
                f"[bold red]failed:[/] {escape(name)}: {escape(why)}",
                highlight=False,
                soft_wrap=True,
            )
        err.print("the tables leave the failed runs out; fix them and run the same command again")
        raise typer.Exit(1)


@app.command("sweep")
@_user_errors
def sweep_command(
    space: Annotated[
        Path,
        typer.Argument(
            help="Space file (YAML: base, space, trials, metric, max_epochs); the example "
            "shipped: src/blockmover/sweeps/full-8.yaml."
        ),
    ],
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Folder for trials.md, trials.json, best-trial.yaml (default: sweeps/SPACE).",
        ),
    ] = None,
    runs_dir: Annotated[
        Path, typer.Option("--runs", help="Folder of the trials' run folders (SPACE-TRIAL).")
    ] = Path("runs"),
    jobs: Jobs = None,
    cpus_per_run: CpusPerRun = 1,
    max_epochs: Annotated[
        int | None,
        typer.Option("--max-epochs", help="Replace the file's max_epochs (a short check)."),
    ] = None,
    address: Address = None,
    data_dir: DataDir = None,
    device: Device = None,
) -> None:
    """Search hyperparameters on dev: Ray Tune, Optuna's TPE, ASHA early stopping.

    Each trial trains an ordinary run folder RUNS/SPACE-TRIAL (resumable, as
    `train`), reports its dev metrics after every epoch, and may be stopped
    early when it trails. Writes OUT/trials.md and OUT/trials.json (every
    trial, ranked by the best epoch's metric) and OUT/best-trial.yaml, the
    best trial's config: `blockmover train --config OUT/best-trial.yaml`.
    The test split is never read.
    """
    with heavy_imports():
        from blockmover.experiments.sweep import sweep

    report = sweep(
        space,
        out=out_dir,
        runs=runs_dir,
        jobs=jobs,
        cpus_per_run=cpus_per_run,
        address=address,
        data_dir=data_dir,
        device=_device(device),
        max_epochs=max_epochs,
        console=err.console,
    )
    best = report.best
    if best is not None:
        out.print(
            f"best trial {escape(best.trial)}: {escape(json.dumps(best.params))}, "
            f"score {best.score:.4f} at epoch {best.best_epoch} -> "
            f"{escape(str(report.paths['best-trial.yaml']))}",
            highlight=False,
            soft_wrap=True,
        )
    for record in report.failed:
        err.print(
            f"[bold red]failed:[/] trial {escape(record.trial)}: {escape(record.error or '?')}",
            highlight=False,
            soft_wrap=True,
        )
    if best is None or report.failed:
        if best is None:
            err.print("no trial finished an epoch: no best trial")
        raise typer.Exit(1)


Seeds = Annotated[str, typer.Option("--seeds", help="A seed or a range, e.g. 0 or 0-4.")]
Folds = Annotated[
    int,
    typer.Option("--folds", help="The k-fold inside train: K folds of the train scenes."),
]


@app.command("kfold")
@_user_errors
def kfold_command(
    runs_dir: Annotated[
        Path, typer.Option("--runs", help="Folder of the k-fold run folders (NAME-foldF-S).")
    ],
    arms: Annotated[
        list[str],
        typer.Option(
            "--arm",
            help="NAME=CONFIG[:key=value,...], e.g. lh=last-hidden:train.epochs=40 "
            "(repeatable; CONFIG a shipped name or a YAML path).",
        ),
    ],
    folds: Folds = 4,
    seeds: Seeds = "0",
    jobs: Jobs = None,
    address: Address = None,
    overrides: Overrides = None,
    data_dir: DataDir = None,
    device: Device = None,
) -> None:
    """Train arms on the scene-grouped k-fold inside train: every fold, seed and arm.

    Statistics it makes possible: each train instruction is scored once per seed by the fold run that never saw its scene,
    so `compare --folds K` pairs arms over 28 held-out worlds (bootstrap over moves and over scenes) instead of dev's 4.

    Each run RUNS/NAME-foldF-S trains on the other folds' train scenes and is
    scored and selected on fold F in place of dev (dev and test are not
    read), one Ray task each, as `reproduce` runs them. Finished runs are
    reused and unfinished ones resume. Then `blockmover compare RUNS/A RUNS/B
    --folds K` judges two arms.
    """
    with heavy_imports():
        from blockmover.experiments.kfold import kfold, seeds_of

    report = kfold(
        runs_dir,
        arms,
        folds=folds,
        seeds=seeds_of(seeds),
        jobs=jobs,
        address=address,
        overrides=overrides or [],
        data_dir=data_dir,
        device=_device(device),
        console=err.console,
    )
    err.print(
        f"{len(report.trained)} trained, {len(report.reused)} already done, "
        f"{len(report.failed)} failed, in {report.seconds:.0f} s"
    )
    for name, why in report.failed.items():
        err.print(f"[bold red]failed:[/] {escape(name)}: {escape(why)}", highlight=False)
    if report.failed:
        raise typer.Exit(1)


@app.command("compare")
@_user_errors
def compare_command(
    prefixes: Annotated[
        list[str],
        typer.Argument(
            help="A B: the baseline's and the candidate's run prefixes (RUNS/full names "
            "RUNS/full-S, or RUNS/full-foldF-S with --folds); with --curves, one or more."
        ),
    ],
    split: Split = "dev",
    seeds: Seeds = "0-4",
    folds: Annotated[
        int, typer.Option("--folds", help="K: the runs are the k-fold's PREFIX-foldF-S.")
    ] = 0,
    probes: Annotated[
        bool, typer.Option("--probes", help="Compare on a probe file, not on a split.")
    ] = False,
    probe_file: Annotated[
        Path | None,
        typer.Option("--file", help="The probe file for --probes (default: the shipped set)."),
    ] = None,
    curves: Annotated[
        bool,
        typer.Option("--curves", help="Held-out learning curves of k-fold runs (their logs)."),
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    data_dir: DataDir = None,
    dataset: Dataset = "blank",
    readout: Annotated[
        str | None,
        typer.Option(
            "--readout",
            help="Read B's targets by this read-out (expectation, most-probable or grid) "
            "instead of its runs' own; with the same prefix for A and B, one run read two ways.",
        ),
    ] = None,
    baseline_readout: Annotated[
        str | None,
        typer.Option(
            "--baseline-readout", help="Read A's targets by this read-out (as --readout)."
        ),
    ] = None,
    mirror_average: Annotated[
        str | None,
        typer.Option(
            "--mirror-average",
            help="Read B's worlds this way (none, every or sides) instead of its runs' own "
            "model.mirror_average; on a split or on --probes.",
        ),
    ] = None,
    baseline_mirror_average: Annotated[
        str | None,
        typer.Option(
            "--baseline-mirror-average", help="Read A's worlds this way (as --mirror-average)."
        ),
    ] = None,
    members: Annotated[
        str | None,
        typer.Option(
            "--members",
            help="B is one model: its runs of these seeds as an ensemble (e.g. 0-2; on the "
            "k-fold one a fold), paired with each of A's --seeds.",
        ),
    ] = None,
    baseline_members: Annotated[
        str | None,
        typer.Option(
            "--baseline-members", help="A is one model, its runs of these seeds (as --members)."
        ),
    ] = None,
) -> None:
    """Seed-paired comparison of runs B against runs A, with bootstrap intervals.

    Statistics: per instruction, B - A (source right or not, target distance) averaged over seeds paired S with S;
    95% percentile intervals from 2000 resamples of whole moves and of whole scenes (the claim about new worlds).

    On --split, on the k-fold's held-out folds (--folds K: each train
    instruction scored by the fold run that never saw its scene), or on a
    probe file (--probes; intervals over start states and scenes). With
    --members (or --baseline-members) a side is its seeds' runs read as one
    model, an ensemble, paired with every seed of the other side.
    """
    with heavy_imports():
        from blockmover.experiments import compare
        from blockmover.experiments.kfold import seeds_of
        from blockmover.predict import mirror_average_choice, readout_choice

    chosen = seeds_of(seeds)

    def ensemble(given: str | None, option: str) -> list[int] | None:
        return seeds_of(given, option) if given is not None else None

    ensembles = (ensemble(baseline_members, "--baseline-members"), ensemble(members, "--members"))
    if curves and any(ensembles):
        raise InputError("--curves reads each run's own log: drop --members and --baseline-members")
    if curves:
        report = compare.fold_curves(prefixes, folds or 4, chosen[0], data_dir)
        typer.echo(json.dumps(report, indent=1))
        return
    if len(prefixes) != 2:
        raise InputError(f"compare takes two run prefixes, A and B, not {len(prefixes)}")
    a, b = prefixes
    _check_dataset(dataset)
    if dataset != "blank" and (folds or probes or probe_file is not None):
        raise InputError("--dataset labeled compares on a labeled split: drop --folds and --probes")
    readouts = (readout_choice(baseline_readout), readout_choice(readout))
    if any(readouts) and (probes or probe_file is not None):
        raise InputError("--readout and --baseline-readout compare on a split: drop --probes")
    for choice in (baseline_mirror_average, mirror_average):
        mirror_average_choice(choice)
    mirrors = (baseline_mirror_average, mirror_average)  # checked above
    if probes or probe_file is not None:
        from blockmover.probes import SHIPPED

        file = probe_file or SHIPPED
        report = compare.compare_probes(a, b, chosen, folds, file, data_dir, mirrors, ensembles)
    else:
        asked = (baseline_readout, readout)  # checked above
        report = compare.compare_runs(
            a, b, split, chosen, folds, data_dir, dataset, asked, mirrors, ensembles
        )
    if as_json:
        typer.echo(json.dumps(report, indent=1))
    else:
        for line in compare.summary(report):
            out.print(line, highlight=False, soft_wrap=True)


@app.command()
@_user_errors
def render(
    run_dirs: RunDirs = None,
    output: Annotated[
        Path,
        typer.Option(
            "--output", "-o", help="Image file (.png or .svg), or a folder with --best/--worst."
        ),
    ] = Path("render.png"),
    curves: Annotated[
        bool, typer.Option("--curves", help="Learning curves from the run's metrics log.")
    ] = False,
    split: Split = "test",
    index: Annotated[
        int | None, typer.Option("--index", help="Which example of the split.")
    ] = None,
    worst: Annotated[
        int | None, typer.Option("--worst", help="The K examples with the largest target error.")
    ] = None,
    best: Annotated[
        int | None, typer.Option("--best", help="The K examples with the smallest target error.")
    ] = None,
    world: Annotated[
        Path | None, typer.Option("--world", help="JSON list of blocks, instead of a split.")
    ] = None,
    instruction: Annotated[str | None, typer.Option("--instruction", help="With --world.")] = None,
    image_format: Annotated[
        str, typer.Option("--format", help="png or svg, for --best/--worst.")
    ] = "png",
    dataset: Dataset = "blank",
    data_dir: DataDir = None,
    device: Device = None,
) -> None:
    """Draw the paper's Figure 3 for examples (before / after, source circled, target crossed)."""
    with heavy_imports():
        from blockmover import viz

    _check_dataset(dataset)
    if curves:
        from blockmover.checkpoint import read_metrics

        if not run_dirs:
            raise InputError("--curves draws a run's metrics log: give its run folder")
        rows = read_metrics(run_dirs[0])
        if not rows:
            raise InputError(f"{run_dirs[0]} has no metrics.jsonl yet; train it first")
        err.print(f"wrote {escape(str(viz.render_curves(output, rows)))}")
        return
    with heavy_imports():
        from blockmover.evaluate import evaluate_members, load_runs

    if world is not None:
        from blockmover.worlds import read_labeled_world

        if not instruction:
            raise InputError("--world needs --instruction")
        blocks, labels = read_labeled_world(world)
        r = _world_mover(run_dirs, device, labels).predict(blocks, instruction, labels)
        path = viz.render_example(
            output,
            blocks,
            instruction,
            source=r.source,
            source_probs=r.source_probs,
            reference_probs=r.reference_probs,
            target=r.target,
            labels=labels,
        )
        err.print(f"wrote {escape(str(path))}")
        return
    members = load_runs(run_dirs or [], _device(device), dataset)
    result = evaluate_members(members, split, data_dir, dataset=dataset)
    paths = viz.render_split_examples(
        result, split, output, index=index, worst=worst, best=best, image_format=image_format
    )
    for path in paths:
        err.print(f"wrote {escape(str(path))}")


@app.command()
@_user_errors
def serve(
    run_dirs: RunDirs = None,
    host: Annotated[
        str, typer.Option("--host", help="Address to bind (loopback by default).")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="TCP port.")] = 8000,
    allow_host: Annotated[
        list[str] | None,
        typer.Option(
            "--allow-host",
            help="A host name clients may use besides localhost, 127.0.0.1, [::1] and --host "
            "(repeatable); any other Host header gets 400, against DNS rebinding.",
        ),
    ] = None,
    body_timeout: Annotated[
        float,
        typer.Option("--body-timeout", help="Seconds a request body may take to arrive (408)."),
    ] = 10.0,
    readout: Readout = None,
    mirror_average: MirrorAverageOption = None,
    data_dir: DataDir = None,
    device: Device = None,
) -> None:
    """Serve an interactive page: load a dev/test scene or drag blocks, type, see the prediction.

    --readout sets the read-out the page starts with; the page can switch it per prediction.
    --mirror-average sets how every prediction reads its world (none: once, the faster).
    """
    with heavy_imports():
        from blockmover.predict import mirror_average_choice, readout_choice

    readout_choice(readout)
    mirror_average_choice(mirror_average)
    with heavy_imports():
        from blockmover.api import DictPredictor, load
        from blockmover.serve import allowed_hosts, run, scene_examples_for_page

    if not 1 <= port <= 65535:
        raise InputError(f"--port takes a TCP port, 1 to 65535, not {port}")
    if not 0 < body_timeout < float("inf"):
        raise InputError(f"--body-timeout takes a number of seconds above 0, not {body_timeout}")
    try:
        hosts = allowed_hosts(host, allow_host or [])
    except ValueError as e:
        raise InputError(f"--host/--allow-host: {e}") from None
    # no run folder: both shipped kinds
    mover = load(list(run_dirs or []), _device(device), readout, mirror_average)
    try:
        scenes, note = scene_examples_for_page(data_dir), ""
    except DataError as e:  # the page still works on its built-in world
        scenes, note = {}, str(e)
        err.print(f"no dev/test scenes for the page: {e}", highlight=False, markup=False)
    err.print(f"blockmover demo on http://{host}:{port}/  (Ctrl-C stops it)", markup=False)
    err.print(f"answering to the host names {', '.join(hosts)}", highlight=False, markup=False)
    run(
        DictPredictor(mover),
        scenes,
        host=host,
        port=port,
        allow_hosts=hosts,
        body_timeout=body_timeout,
        scenes_note=note,
    )


def _percent(fraction: float | None) -> str:
    return "" if fraction is None else f"{100 * fraction:.1f}%"


def _cells(row: dict) -> list[str]:
    """The five metrics as table cells, in the paper's column order, formatted as the tables."""
    from blockmover.experiments.tables import cell

    return [cell(key, row.get(key)) for key in METRIC_COLUMNS]


if __name__ == "__main__":
    app()
