"""Run-folder files: one writer and one reader for each.

A run folder holds `config.yaml`, `config.json`, `vocab.json`, `metrics.jsonl` (one line per
epoch), `best.safetensors` and `last.safetensors` (weights only; the config and vocabulary ride
along as metadata, so a weights file loads without executing code), `state.pt` (optimizer and
random generator state for resuming; loaded with `weights_only=True`), `provenance.json`, and
`.lock`, which the one process writing the folder holds (`lock_run_folder`).
Every file is written by `files.write_file` (a synced temporary file renamed into place), so a
killed run or a full disk never leaves half a file, and a refused write is a WriteError naming
the file.

Run folders are shared and downloaded, so reading one trusts nothing in it: a file that is not
what its name says is a CheckpointError naming it, never a library traceback.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pickle
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save

from blockmover.errors import CheckpointError, RunError
from blockmover.files import plain_cause, remove_temporaries, write_file

BEST, LAST, STATE, METRICS = "best.safetensors", "last.safetensors", "state.pt", "metrics.jsonl"
LOCK = ".lock"


def shipped_weights() -> Path:
    """The folder of the weights that ship inside the package: `weights/NAME/seed-S/`."""
    return Path(str(resources.files("blockmover") / "weights"))


def shipped_members(name: str) -> list[Path]:
    """The run folders of the shipped weights `name`, one per member holding a `BEST`, in seed
    order (`seed-S` with S a number; any other folder is not a member)."""
    found = [d for d in (shipped_weights() / name).glob("seed-*") if (d / BEST).is_file()]
    seeded = [d for d in found if d.name.removeprefix("seed-").isdigit()]
    return sorted(seeded, key=lambda d: int(d.name.removeprefix("seed-")))


# The score caches `experiments.tables` writes into a run folder without taking its lock: a
# lock holder must not take their temporaries, which may be a live write's.
EVAL_CACHE = "eval-"


def write_text(path: Path, text: str) -> None:
    """A run folder's text file, through the one writer (`files.write_file`)."""
    write_file(path, text)


class HasWeights(Protocol):
    """A module, or anything else with its state dict (every `model.ModelFamily`)."""

    def state_dict(self) -> dict[str, Any]: ...


def save_weights(path: Path, module: HasWeights, metadata: dict[str, Any]) -> None:
    """Weights as safetensors; metadata values are JSON-encoded strings."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    meta = {k: json.dumps(v) for k, v in metadata.items()}
    write_file(path, save(tensors, metadata=meta))


def damaged_weights(path: Path, reason: str) -> CheckpointError:
    """The one message for a weights file that cannot be used."""
    return CheckpointError(
        f"{path} is damaged or not a blockmover weights file ({reason}); "
        "train the run again or fetch the folder again"
    )


def _short(err: BaseException) -> str:
    """A library's reason in one line, without advice to load unsafely (torch suggests
    `weights_only=False` for a file it refuses: never do that for a shared run folder)."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    if "weights_only" in str(err) or "Weights only load failed" in text:
        return "it holds objects other than tensors and plain values"
    return text if len(text) <= 160 else text[:157] + "..."


def read_header(path: Path) -> tuple[dict[str, tuple[int, ...]], dict[str, Any]]:
    """(tensor name -> shape, metadata) of a safetensors file, from its header alone: nothing
    is loaded or allocated, so the shapes can be checked before a model is built."""
    try:
        with safe_open(str(path), framework="pt") as handle:
            raw = handle.metadata() or {}
            shapes = {k: tuple(handle.get_slice(k).get_shape()) for k in handle.keys()}  # noqa: SIM118
    except (OSError, SafetensorError, ValueError) as err:
        raise damaged_weights(path, _short(err)) from None
    except Exception as err:  # safetensors raises plain Exceptions for some bad headers
        raise damaged_weights(path, f"{type(err).__name__}: {_short(err)}") from None
    meta = {}
    for key, value in raw.items():
        try:
            meta[key] = json.loads(value)
        except (json.JSONDecodeError, RecursionError):
            raise damaged_weights(path, f"its metadata '{key}' is not JSON") from None
    return shapes, meta


def load_weights(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(state dict, metadata) of a safetensors file; CheckpointError names an unreadable one.
    A reader that builds a model from the metadata checks `read_header`'s shapes first."""
    _, meta = read_header(path)
    try:
        return load_file(str(path)), meta
    except (OSError, SafetensorError, ValueError, RuntimeError) as err:
        raise damaged_weights(path, _short(err)) from None


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Serialized in memory, then written as any file: a full disk is a WriteError naming
    `path`, where torch's own writer would fail with an internal RuntimeError."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_file(path, buffer.getvalue())


def load_state(path: Path) -> dict[str, Any]:
    """The resume state, loaded with `weights_only=True` (tensors and plain types only)."""
    try:
        state = torch.load(path, weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as err:
        raise damaged_state(path, _short(err)) from None
    except Exception as err:  # a crafted pickle can raise nearly anything while it is refused
        raise damaged_state(path, f"{type(err).__name__}: {_short(err)}") from None
    if not isinstance(state, dict):
        raise damaged_state(path, f"it holds a {type(state).__name__}, not a dict")
    return state


def damaged_state(path: Path, reason: str) -> CheckpointError:
    return CheckpointError(
        f"{path} is damaged or not a blockmover resume state ({reason}); "
        "delete the run folder (or that file) to start over"
    )


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    """The metrics log, one dict per epoch; CheckpointError names a line that is not one."""
    path = Path(run_dir) / METRICS
    if not path.exists():
        return []
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise CheckpointError(f"cannot read {path} ({_short(err)})") from None
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            row = None
        if not isinstance(row, dict):
            raise CheckpointError(
                f"{path}, line {number}, is not a metrics record (one JSON object a line); "
                "delete the run folder to start over"
            )
        rows.append(row)
    return rows


@contextlib.contextmanager
def lock_run_folder(run_dir: Path) -> Iterator[None]:
    """Hold the run folder's writer lock for the block, or RunError naming the folder and the
    pid of the process that holds it.

    An OS lock (`flock` on `.lock`): the kernel releases it when its holder exits, however it
    exits, so a run killed with -9 never leaves a stale lock and a resume never waits. The lock
    file itself stays (deleting it would let two writers lock two different files). A writer
    killed in the middle of a write leaves that write's temporary file (`files.write_file`);
    whoever takes the lock next removes it (`files.remove_temporaries`), but for those of the
    score caches (`EVAL_CACHE`), which are written without the lock.
    """
    import fcntl  # Unix; the trainer runs on Linux and macOS

    path = Path(run_dir) / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as err:
        raise RunError(f"cannot create the lock file {path}: {plain_cause(err)}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            raise RunError(
                f"{run_dir} is being written by another process (pid {holder}); "
                "wait for it to finish or stop it, or give another folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        remove_temporaries(run_dir, spare=(EVAL_CACHE,))  # no live write of ours is under way
        yield
    finally:
        os.close(fd)  # releases the lock


def write_metrics(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    write_text(Path(run_dir) / METRICS, "".join(json.dumps(r) + "\n" for r in rows))
