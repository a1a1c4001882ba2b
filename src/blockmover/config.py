"""Typed configuration: the paper's settings as defaults, overrides from YAML or `key=value`.

Defaults follow "Training Details" of Tan & Bansal (2018). Where the paper is silent the value
is ours (chosen on the dev split) and the field's comment says so. A shipped config
(`configs/*.yaml`) holds only its differences from these defaults. Unknown keys are rejected
with the list of valid ones.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException


class ConfigError(ValueError):
    """A config name, file, key or value that cannot be used; the message says what to do."""


@dataclass
class ModelConfig:
    """Section "Models". `attention`, `features` and `joint` select the paper's variants."""

    kind: str = "source-target"  # registry key: source-target | bisk-ffn | bisk-rnn
    attention: str = "cnn"  # cnn | last-hidden | dual  (section "Bilinear Attention Modules")
    features: str = "all"  # all (coords + 4 corners + 4 edges + stack) | position (coords only)
    # Share embeddings, LSTM, block encoder and bilinear matrices (section "Joint Training").
    joint: bool = True
    embedding_dim: int = 256  # paper: 256
    hidden_dim: int = 256  # paper: LSTM 256
    block_dim: int = 64  # paper: block embedding 64
    cnn_kernel_sizes: list[int] = field(default_factory=lambda: [3, 4, 5])  # ours (Kim 2014's)
    cnn_filters: int = 100  # ours, per kernel size (Kim 2014's)
    offset_hidden: int = 128  # ours: width of the offset MLP W_1
    dropout: float = 0.2  # paper: before and after the LSTM
    board_half_extent: float = 1.0  # ours: metres, centre to edge, for corner/edge features
    feature_scale: float = 4.0  # ours (dev): block features are metres times this
    # bisk-ffn only: one-hot word positions read (Bisk 2016's 80-id input); longer ones are cut.
    max_words: int = 80


@dataclass
class LossConfig:
    """Section "Inference: Sampling vs Expectation"."""

    target: str = "expectation"  # expectation | sampling
    anneal: bool = True  # sampling only: expectation -> N-sample averages -> one sample
    anneal_samples: list[int] = field(default_factory=lambda: [20, 15, 10, 8, 6, 5, 4, 3, 2, 1])
    anneal_expectation_epochs: int = 8  # ours: epochs of expectation loss before sampling
    anneal_stage_epochs: int = 1  # ours: epochs per N stage
    samples: int = 8  # ours: K (reference, offset) sample pairs per instruction for REINFORCE
    offset_std: float = 1.0  # ours: sigma of the offset Gaussian, block lengths
    source_weight: float = 5.0  # ours (dev): joint loss = source_weight * L_src + L_tgt
    # nll: -log P(S = gold) (the paper) | position: squared error of a predicted source position
    source: str = "nll"


@dataclass
class TrainConfig:
    """Section "Training Details": Adam 1e-3, clipping on the LSTM, weight decay, noise."""

    epochs: int = 20  # ours (dev: the best epochs fall between 8 and 20)
    batch_size: int = 32  # ours
    lr: float = 1e-3  # paper
    weight_decay: float = 1e-6  # ours (paper: "weight decay for all trainable variables")
    clip_norm: float = 5.0  # ours (paper: clipping on the LSTM parameters)
    local_noise: float = 0.1  # paper: block lengths, 2D (x, z), each block independently
    global_noise: float = 1.0  # paper: block lengths, 2D (x, z) shift
    global_noise_on: str = "target"  # target | world | none  (see README "Deviations")
    # Dev score picking the epoch: combined | source_acc | target_mean | dev_loss (the objective)
    selection: str = "combined"
    threads: int = 0  # 0: torch's default (all cores)


@dataclass
class Config:
    """Everything one training run needs; saved as `config.yaml` in the run folder."""

    name: str = "full"
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def shipped_configs() -> dict[str, Path]:
    """Name -> path of each config shipped inside the package."""
    folder = resources.files("blockmover") / "configs"
    return {Path(p.name).stem: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".yaml")}


def valid_keys(node: Any = None, prefix: str = "") -> list[str]:
    """All dotted keys a config accepts, e.g. `train.epochs`."""
    node = Config() if node is None else node
    keys = []
    for f in dataclasses.fields(node):
        value = getattr(node, f.name)
        if dataclasses.is_dataclass(value):
            keys += valid_keys(value, f"{prefix}{f.name}.")
        else:
            keys.append(f"{prefix}{f.name}")
    return keys


def _merge(base: Any, other: Any, where: str) -> Any:
    try:
        return OmegaConf.merge(base, other)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or "?"
        reason = str(getattr(err, "msg", err)).splitlines()[0]
        raise ConfigError(
            f"{where}: cannot use key '{key}': {reason}. Valid keys: {', '.join(valid_keys())}"
        ) from None


def load_config(name_or_path: str = "full", overrides: list[str] | None = None) -> Config:
    """Build a config from a shipped name or a YAML path, then apply `key=value` overrides."""
    shipped = shipped_configs()
    if name_or_path in shipped:
        path = shipped[name_or_path]
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(
                f"no config named '{name_or_path}': give one of {', '.join(sorted(shipped))} "
                "(see `blockmover configs`) or the path of a YAML file"
            )
    schema = OmegaConf.structured(Config(name=path.stem))
    try:
        from_file = OmegaConf.load(path)
    except Exception as err:  # yaml errors come in many types
        raise ConfigError(f"{path}: not valid YAML ({err})") from None
    cfg = _merge(schema, from_file, str(path))
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set takes key=value, got '{item}'")
        key = item.split("=", 1)[0].strip()
        if key not in valid_keys():
            raise ConfigError(
                f"unknown key '{key}' in --set. Valid keys: {', '.join(valid_keys())}"
            )
        cfg = _merge(cfg, OmegaConf.from_dotlist([item]), f"--set {item}")
    return OmegaConf.to_object(cfg)  # type: ignore[return-value]


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """Plain dict (for YAML, checkpoints and provenance)."""
    return dataclasses.asdict(cfg)


def config_from_dict(values: dict[str, Any]) -> Config:
    """Inverse of `config_to_dict`, strict about keys."""
    return OmegaConf.to_object(_merge(OmegaConf.structured(Config), values, "saved config"))  # type: ignore[return-value]


def save_config(cfg: Config, path: Path) -> None:
    path.write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg)))
