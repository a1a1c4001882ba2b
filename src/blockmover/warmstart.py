"""A run that starts from another run's weights (`train.init_from`; ours).

The paper trains every model from a fresh initialisation ("Training Details"). A blank run may
instead start from a model trained on the labeled half of the Bisk data: the labeled sentences
then teach their spatial language once, in a shared pretraining, rather than inside every
epoch of every run (docs/best.md, "After v14: a shared labeled pretraining").

- `train.init_from` is a run folder, a `.safetensors` weights file, or `shipped:NAME`, the
  weights that ship inside the package under `weights/NAME/seed-S/` for the run's own seed S;
  `{seed}` in a path is the run's seed. Resolved by `start_path`.
- The run's vocabulary is the start's, in its order, with the words of this run's training
  sentences it lacks appended (`start_vocab`), so every word vector the start learned is kept
  at its id. The appended words' vectors are those of a fresh model built with the run's seed.
- Every other tensor is copied as it is, and must have this run's shape (`load_start`): the
  start must be the same model (the `model` settings that shape the weights). The loss's own
  parameters, Adam's state and the weight average start fresh, as the epoch count does.
- The run's provenance records what it started from: the file, its SHA-256, and the start's
  config, seed and epoch. A resumed run checks the file is still the one it started from.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from blockmover.checkpoint import BEST, load_weights, shipped_members, shipped_weights
from blockmover.config import LabelSpelling
from blockmover.data import Vocab
from blockmover.errors import TrainingError
from blockmover.model import ModelFamily

__all__ = [
    "SHIPPED_PREFIX",
    "StartWeights",
    "load_start",
    "read_start",
    "start_path",
    "start_vocab",
]

SHIPPED_PREFIX = "shipped:"
"""`train.init_from: shipped:NAME` -> `weights/NAME/seed-S/best.safetensors` inside the package."""

EMBEDDING = "embedding.weight"
"""The tensors whose rows are the vocabulary's words: the only ones that may grow."""


@dataclass(frozen=True)
class StartWeights:
    """What a run starts from: the tensors, the start's vocabulary (without <pad> and <unk>)
    and what the run's provenance records of it."""

    state: dict[str, torch.Tensor]
    words: list[str]
    record: dict[str, Any]


def start_path(value: str, seed: int) -> Path:
    """The weights file `train.init_from` names for a run of `seed`, or TrainingError saying
    what to give."""
    if value.startswith(SHIPPED_PREFIX):
        name = value.removeprefix(SHIPPED_PREFIX)
        weights = shipped_weights()
        shipped = (
            sorted(d.name for d in weights.iterdir() if d.is_dir()) if weights.is_dir() else []
        )
        if name not in shipped:
            raise TrainingError(
                f"train.init_from={value}: this install ships no weights named '{name}' "
                f"(it ships: {', '.join(shipped) or 'none'})"
            )
        members, folder = shipped_members(name), weights / name / f"seed-{seed}"
        if folder not in members:
            seeds = [d.name.removeprefix("seed-") for d in members]
            raise TrainingError(
                f"train.init_from={value}: it ships seeds {', '.join(seeds) or 'none'}, not seed "
                f"{seed}; train with one of those seeds or give a run folder"
            )
        return folder / BEST
    path = Path(value.replace("{seed}", str(seed)))
    if path.is_dir():
        path = path / BEST
    if not path.is_file():
        raise TrainingError(
            f"train.init_from={value}: no weights at {path}; give a run folder, its "
            f"{BEST}, or {SHIPPED_PREFIX}NAME for weights that ship inside the package"
        )
    return path


def read_start(value: str, seed: int) -> StartWeights:
    """Read the weights `train.init_from` names (CheckpointError names a damaged file)."""
    path = start_path(value, seed)
    state, meta = load_weights(path)
    words = meta.get("vocab")
    if not isinstance(words, list) or not all(isinstance(w, str) for w in words):
        raise TrainingError(
            f"train.init_from={value}: {path} has no vocabulary in its metadata; give the "
            f"{BEST} of a run folder"
        )
    found = meta.get("config")
    config: dict[str, Any] = found if isinstance(found, dict) else {}
    record = {
        "value": value,
        "path": str(path.resolve()),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "config": config.get("name"),
        "seed": config.get("seed"),
        "epoch": meta.get("epoch"),
    }
    return StartWeights(state, list(words), record)


def start_vocab(
    start: StartWeights, texts: list[str], min_count: int, spelling: LabelSpelling
) -> Vocab:
    """The start's words in their order, then this run's new words (`Vocab.build`'s, sorted)."""
    known = set(start.words)
    new = [w for w in Vocab.build(texts, min_count).to_list() if w not in known]
    return Vocab([*start.words, *new], spelling)


def load_start(model: ModelFamily, start: StartWeights) -> None:
    """Copy the start's tensors into `model` (built with the run's vocabulary), in place.

    Each tensor must be one of the model's with its shape, but for the word vectors, of which
    the start's rows overwrite the first rows (the run's vocabulary begins with the start's)."""
    own = model.state_dict()
    missing = sorted(set(own) - set(start.state))
    extra = sorted(set(start.state) - set(own))
    if missing or extra:
        first = (missing or extra)[0]
        raise TrainingError(
            f"train.init_from={start.record['value']}: not this config's model "
            f"({'it lacks' if missing else 'it has an extra tensor'} {first}); start from a run "
            "with the same model settings"
        )
    with torch.no_grad():
        for name, tensor in start.state.items():
            target = own[name]
            grows = (
                name.endswith(EMBEDDING)
                and tensor.shape[1:] == target.shape[1:]
                and len(tensor) <= len(target)
            )
            if tensor.shape == target.shape:
                target.copy_(tensor)
            elif grows:  # the start's words are the run's first words
                target[: len(tensor)].copy_(tensor)
            else:
                raise TrainingError(
                    f"train.init_from={start.record['value']}: not this config's model ({name} "
                    f"is {tuple(tensor.shape)} there, {tuple(target.shape)} here); start from "
                    "a run with the same model settings"
                )
