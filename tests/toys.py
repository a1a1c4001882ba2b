"""Tiny configs and synthetic worlds for fast tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from blockmover.checkpoint import LOCK
from blockmover.config import Config, load_config
from blockmover.data import Vocab, collate

TINY = [
    "model.embedding_dim=16",
    "model.hidden_dim=16",
    "model.block_dim=8",
    "model.cnn_filters=4",
    "model.offset_hidden=8",
]


def tiny_config(name: str = "full", extra: list[str] | None = None) -> Config:
    """A shipped config shrunk so that a test trains in a second."""
    return load_config(name, [*TINY, *(extra or [])])


SENTENCES = [
    "move the left block to the right",
    "put the top block on the stack",
    "take the block at the bottom and move it up",
    "the rightmost block goes left",
]


def toy_batch(size: int = 4, blocks: int = 5, seed: int = 0, labeled: bool = False):
    """A random batch of worlds (metres, on the table) with toy sentences; `labeled`: block j
    carries the label "j", which each sentence's last word spells for one block."""
    rng = np.random.default_rng(seed)
    worlds = [
        np.c_[
            rng.uniform(-0.8, 0.8, blocks), np.full(blocks, 0.0762), rng.uniform(-0.8, 0.8, blocks)
        ]
        for _ in range(size)
    ]
    texts = [
        f"{SENTENCES[i % len(SENTENCES)]} {i}" for i in range(size)
    ]  # one word tells them apart
    names = [str(j) for j in range(blocks)]
    vocab = Vocab.build(texts + names if labeled else texts)
    sources = [int(i % blocks) for i in range(size)]
    targets = [w[(s + 1) % blocks] + [0.1524, 0, 0] for w, s in zip(worlds, sources, strict=True)]
    labels = [vocab.label_ids(names) for _ in worlds] if labeled else None
    return vocab, collate(worlds, [vocab.encode(t) for t in texts], sources, targets, labels)


def forward(model, batch):
    """Run a model on a Batch."""
    return model(batch.words, batch.lengths, batch.world, batch.block_mask, batch.labels)


def toy_epoch(cfg: Config, vocab: Vocab, batch, criterion_type=None, **epoch_args) -> dict:
    """One `train._train_epoch` of a fresh model of `cfg` over `batch` (a new Adam, the first
    annealing stage, generator seed 0, the CPU); `epoch_args` go to `_train_epoch` (`vertical`,
    `templated`, ...). `criterion_type` replaces `losses.Criterion`, for a spy."""
    import torch

    from blockmover.losses import Criterion, annealing_schedule
    from blockmover.model import build_model
    from blockmover.optim import Adam
    from blockmover.train import _train_epoch

    model = build_model(cfg.model, len(vocab))
    criterion = (criterion_type or Criterion)(cfg.loss, model.sentence_dim)
    optimizer = Adam(list(model.parameters()) + list(criterion.parameters()), 1e-3, 0.0)
    stage = annealing_schedule(cfg.loss, 1)[0]
    generator = torch.Generator().manual_seed(0)
    return _train_epoch(
        model, criterion, optimizer, batch, cfg, stage, generator, torch.device("cpu"), **epoch_args
    )


def imports_torch_dynamo(code: str) -> bool:
    """Whether running `code` in a fresh interpreter leaves torch._dynamo imported (about 1 s
    of start-up on the Xeon machine)."""
    code += "\nimport sys\nprint('torch._dynamo' in sys.modules)\n"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return done.stdout.strip().splitlines()[-1] == "True"


def alive(pid: int) -> bool:
    """Running: some thread of it is not a zombie (a zombie waiting for a reaper counts as gone).
    The threads count: a killed process's leader can be a zombie while its other threads (OpenMP's)
    are still exiting, and its files, the run folder's lock among them, close only after them."""
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except (FileNotFoundError, ProcessLookupError):
        return False
    for task in tasks:
        try:
            if "\nState:\tZ" not in (task / "status").read_text():
                return True
        except (FileNotFoundError, ProcessLookupError):  # the thread ended as it was read
            continue
    return False


def lock_holder(folder: Path) -> int | None:
    """The pid in a run folder's lock file, or None before one is written."""
    try:
        text = (folder / LOCK).read_text().strip()
    except FileNotFoundError:
        return None
    return int(text) if text.isdigit() else None
