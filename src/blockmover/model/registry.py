"""`build_model(cfg, vocab_size)`: the one place that turns a ModelConfig into a module.

`MODELS` is keyed by `model.kind`; each entry builds a `ModelFamily`. To add a family, add a
`ModelKind` member in `config.py` and its builder here; the registry tests pick it up.
"""

from __future__ import annotations

from collections.abc import Callable

from blockmover.config import ModelConfig, ModelKind
from blockmover.model.baselines import BiskBaseline
from blockmover.model.model import NonJointModel, SourceTargetModel
from blockmover.model.output import ModelFamily


def _source_target(cfg: ModelConfig, vocab_size: int) -> ModelFamily:
    """The paper's model: one jointly trained SourceTargetModel, or two (`model.joint: false`)."""
    return SourceTargetModel(cfg, vocab_size) if cfg.joint else NonJointModel(cfg, vocab_size)


MODELS: dict[ModelKind, Callable[[ModelConfig, int], ModelFamily]] = {
    ModelKind.SOURCE_TARGET: _source_target,
    ModelKind.BISK_FFN: BiskBaseline,
    ModelKind.BISK_RNN: BiskBaseline,
}


def build_model(cfg: ModelConfig, vocab_size: int) -> ModelFamily:
    """The model `cfg.kind` names, for a vocabulary of `vocab_size` ids."""
    return MODELS[ModelKind(cfg.kind)](cfg, vocab_size)
