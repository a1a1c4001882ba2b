"""A run folder's own files and its resume point: training stopped at any point resumes from
the last finished epoch with the same numbers.

`resume_point` reads a folder (and only reads) to say where its run starts; `restore` loads the
resume state into the run's objects; `write_run_files` writes the config, vocabulary and
provenance. Every file that cannot be used names itself in a `RunError` or `CheckpointError`
before the trainer writes anything, so a resume that fails leaves the folder as it was.
"""

from __future__ import annotations

import errno
import json
import math
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

import blockmover
from blockmover.checkpoint import (
    BEST,
    STATE,
    damaged_state,
    load_state,
    read_metrics,
    write_text,
)
from blockmover.config import Config, TrainData, config_from_dict, config_to_dict, config_yaml
from blockmover.data import DATASETS, TRAIN_DATASETS, Vocab
from blockmover.download import DATA_FILES
from blockmover.errors import BlockmoverError, Interrupted, RunError, TrainingError, WriteError
from blockmover.losses import Criterion
from blockmover.model import ModelFamily
from blockmover.optim import Adam
from blockmover.selection import PartChoice, WeightAverage
from blockmover.warmstart import StartWeights

__all__ = [
    "Resume",
    "check_same_start",
    "provenance",
    "restore",
    "resumable",
    "resume_point",
    "stopped",
    "where_it_stopped",
    "write_run_files",
]


def provenance(cfg: Config, device: torch.device) -> dict[str, Any]:
    """What produced a run: code, versions, data, machine."""
    root = Path(blockmover.__file__).resolve().parent
    try:
        commit = (
            subprocess.run(
                ["git", "-C", str(root), "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            or "unknown"
        )
        dirty = bool(
            subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
        )
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "unknown", False
    return {
        "commit": commit,
        "dirty": dirty,
        "blockmover": blockmover.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": str(device),
        "threads": torch.get_num_threads(),
        "data_sha256": {
            f: DATA_FILES[f]
            for dataset in TRAIN_DATASETS[TrainData(cfg.train.data)][1]
            for f in DATASETS[dataset].values()
        },
        "config": cfg.name,
        "seed": cfg.seed,
    }


@dataclass
class Resume:
    start_epoch: int = 0
    best_score: float = math.inf
    best_epoch: int = -1


def resume_point(cfg: Config, out_dir: Path) -> Resume:
    """Where to start: epoch 0 in a new folder, else after the last finished epoch of the run
    there, which must be this config. Reads only; every file it reads names itself if unusable."""
    if not (out_dir / STATE).exists():
        return Resume()
    path = out_dir / "config.json"
    try:
        text = path.read_text(encoding="utf-8")
        saved = config_from_dict(json.loads(text), where=str(path))
    except FileNotFoundError:
        raise RunError(
            f"{out_dir} has a {STATE} but no config.json; delete the folder to start over"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise RunError(
            f"{path} is not a readable run config ({err}); delete the run folder to start over"
        ) from None
    if resumable(config_to_dict(saved)) != resumable(config_to_dict(cfg)):
        raise TrainingError(
            f"{out_dir} holds a run of a different config; give another --out or delete it"
        )
    read_metrics(out_dir)  # a damaged log names itself now, not after the data loads
    state = load_state(out_dir / STATE)
    try:
        start, best_score, best_epoch = state["epoch"], state["best_score"], state["best_epoch"]
        if isinstance(start, bool) or not isinstance(start, int) or start < 1:
            raise ValueError(f"epoch {start!r}")
        return Resume(start, float(best_score), int(best_epoch))
    except (KeyError, TypeError, ValueError) as err:
        raise damaged_state(out_dir / STATE, f"no usable {err}") from None


def restore(
    out_dir: Path,
    model: ModelFamily,
    criterion: Criterion,
    optimizer: Adam,
    generator: torch.Generator,
    average: WeightAverage | None = None,
    choice: PartChoice | None = None,
) -> None:
    """Load the resume state into the objects of a run, or CheckpointError naming the file."""
    path = out_dir / STATE
    state = load_state(path)
    try:
        if average is not None:
            average.load_state_dict(state["average"])
        if choice is not None:
            choice.restore(state["parts"], out_dir / BEST)
        model.load_state_dict(state["model"])
        criterion.load_state_dict(state["criterion"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        generator.set_state(state["generator"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        reason = str(err).strip().splitlines()[0][:160] if str(err).strip() else repr(err)
        raise damaged_state(path, f"it does not fit this run: {reason}") from None


def write_run_files(
    cfg: Config,
    out_dir: Path,
    vocab: Vocab,
    device: torch.device,
    fresh: bool,
    start: dict[str, Any] | None = None,
) -> None:
    """config.yaml and config.json (a resumed run may have more epochs); in a new folder also
    vocab.json and provenance.json, which records the weights the run started from (`start`,
    `warmstart.StartWeights.record`) under "init_from". Each through a temporary file and a
    rename."""
    write_text(out_dir / "config.yaml", config_yaml(cfg))
    write_text(out_dir / "config.json", json.dumps(config_to_dict(cfg), indent=2))
    if fresh:
        made = provenance(cfg, device)
        if start is not None:
            made["init_from"] = start
        write_text(out_dir / "vocab.json", json.dumps(vocab.to_list()))
        write_text(out_dir / "provenance.json", json.dumps(made, indent=2))


def check_same_start(out_dir: Path, start: StartWeights) -> None:
    """A resumed run that started from other weights (`train.init_from`) must find the same
    file there: its vocabulary begins with theirs. TrainingError otherwise."""
    path = out_dir / "provenance.json"
    try:
        began = json.loads(path.read_text(encoding="utf-8")).get("init_from") or {}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        raise RunError(
            f"{path} is missing or not readable, and it says what this run started from; "
            "delete the run folder to start over"
        ) from None
    if not isinstance(began, dict) or began.get("sha256") != start.record["sha256"]:
        raise TrainingError(
            f"{out_dir} started from other weights than {start.record['path']} holds now "
            f"(train.init_from={start.record['value']}); give another --out or delete it"
        )


def resumable(values: dict[str, Any]) -> dict[str, Any]:
    """A resumed run may be given more epochs or another thread count (from then on its numbers
    are those of that count, which changes the kernels' sums: docs/speed.md); every other
    setting must match."""
    free = ("epochs", "threads")
    return {**values, "train": {k: v for k, v in values["train"].items() if k not in free}}


def where_it_stopped(out_dir: Path, cfg: Config, again: str) -> str:
    """What a stopped run has saved and where `again` (how to go on) resumes it. Its files are
    each whole (renamed into place), so the saved state's epoch count is what a resume skips."""
    try:
        done = int(load_state(out_dir / STATE)["epoch"]) if (out_dir / STATE).exists() else 0
    except (BlockmoverError, KeyError, TypeError, ValueError):
        done = 0
    if done >= cfg.train.epochs:
        return f"{out_dir} holds all {done} epochs, finished"
    saved = f"{done} of {cfg.train.epochs} epochs finished" if done else "no epoch finished yet"
    return f"{out_dir} is whole, {saved}: {again} it resumes from epoch {done}"


def stopped(stop: BaseException, out_dir: Path, cfg: Config, empty: bool) -> BaseException | None:
    """The error a run stopped by a refused file or a signal ends with, saying what it kept and
    how to go on (`empty`: the folder was new and was removed), or None for any other error."""
    if isinstance(stop, WriteError):  # the disk refused a file
        room = stop.code in (errno.ENOSPC, errno.EDQUOT)
        fix = (
            "once there is room (or give --out a copy of the folder on a disk with room)"
            if room
            else "once the folder can be written"
        )
        advice = (
            f"nothing was kept: run the same command again {fix}"
            if empty
            else where_it_stopped(out_dir, cfg, f"run the same command again {fix} and")
        )
        return WriteError(stop.path, stop.cause, stop.code, advice)
    if isinstance(stop, KeyboardInterrupt):  # Ctrl-C, or SIGTERM through the CLI
        signum = stop.signum if isinstance(stop, Interrupted) else None
        note = (
            "nothing was kept: run the same command again to start"
            if empty
            else where_it_stopped(out_dir, cfg, "run the same command again and")
        )
        return Interrupted(signum, note)
    return None
