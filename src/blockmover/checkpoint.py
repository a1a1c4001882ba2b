"""Run-folder files: one writer and one reader for each.

A run folder holds `config.yaml`, `vocab.json`, `metrics.jsonl` (one line per epoch),
`best.safetensors` and `last.safetensors` (weights only; the config and vocabulary ride along
as metadata, so a weights file loads without executing code), `state.pt` (optimizer and random
generator state for resuming; loaded with `weights_only=True`), `provenance.json`.
Every file is written to a temporary name and renamed, so a killed run never leaves half a file.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from blockmover.errors import CheckpointError

BEST, LAST, STATE, METRICS = "best.safetensors", "last.safetensors", "state.pt", "metrics.jsonl"


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """Call `write(tmp_path)` then rename onto `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


class HasWeights(Protocol):
    """A module, or anything else with its state dict (every `model.ModelFamily`)."""

    def state_dict(self) -> dict[str, Any]: ...


def save_weights(path: Path, module: HasWeights, metadata: dict[str, Any]) -> None:
    """Weights as safetensors; metadata values are JSON-encoded strings."""
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    meta = {k: json.dumps(v) for k, v in metadata.items()}
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata=meta))


def load_weights(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(state dict, metadata) from a safetensors file; CheckpointError names an unreadable one."""
    try:
        with safe_open(str(path), framework="pt") as handle:
            meta = {k: json.loads(v) for k, v in (handle.metadata() or {}).items()}
        return load_file(str(path)), meta
    except (OSError, SafetensorError, json.JSONDecodeError) as err:
        raise CheckpointError(
            f"{path}: cannot read it as a blockmover weights file ({err}); train the run again"
        ) from None


def save_state(path: Path, state: dict[str, Any]) -> None:
    atomic_write(path, lambda tmp: torch.save(state, tmp))


def load_state(path: Path) -> dict[str, Any]:
    try:
        return torch.load(path, weights_only=True)
    except (OSError, RuntimeError, EOFError) as err:
        raise CheckpointError(
            f"{path}: cannot read this resume state ({err}); delete the run folder to start over"
        ) from None


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / METRICS
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def write_metrics(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    write_text(Path(run_dir) / METRICS, "".join(json.dumps(r) + "\n" for r in rows))
