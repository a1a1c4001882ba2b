"""Typed configuration: the paper's settings as defaults, overrides from YAML or `key=value`.

Defaults follow "Training Details" of Tan & Bansal (2018). Where the paper is silent the value
is ours (chosen on the dev split) and the field's comment says so. A shipped config
(`configs/*.yaml`) holds only its differences from these defaults. Unknown keys are rejected
with the list of valid ones.

Every choice between variants is a string-valued enum (`Choice`): the YAML files and saved
configs hold the plain strings (`attention: last-hidden`), the loader turns them into members and
refuses any other value when the config loads, naming the valid ones. Each registry (attention
modules, model families, losses, selection scores) is a dict keyed by its enum, so adding a
variant is one member here plus one registry entry.

OmegaConf (with PyYAML, about 0.1 s to import) is imported only where a YAML file, a `--set`
override or a merge needs it: a config read back from a run folder or a weights file, whose
values already have their fields' types, becomes a `Config` without it (`config_from_dict`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar, cast, get_args, get_origin, get_type_hints

from blockmover.constants import BOARD_HALF_EXTENT
from blockmover.errors import ConfigError
from blockmover.files import write_file

__all__ = [
    "Attention",
    "Choice",
    "ClipScope",
    "Config",
    "ConfigError",
    "Features",
    "LabelSpelling",
    "GlobalNoise",
    "LastHiddenContext",
    "LossConfig",
    "MirrorAverage",
    "ModelConfig",
    "ModelKind",
    "PartSelection",
    "Precision",
    "Selection",
    "SourceLoss",
    "SyntheticGrammar",
    "TargetDistance",
    "TargetLoss",
    "TargetReadout",
    "TrainConfig",
    "TrainData",
    "config_from_dict",
    "check_ranges",
    "config_to_dict",
    "config_yaml",
    "load_config",
    "save_config",
    "shipped_configs",
]

C = TypeVar("C", bound="Choice")
D = TypeVar("D")


class Choice(str, Enum):
    """A config choice: compares, hashes, prints and serialises as its string value."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)

    @classmethod
    def names(cls) -> list[str]:
        """The valid values, in declaration order."""
        return [str(member.value) for member in cls]

    @classmethod
    def parse(cls: type[C], value: object, key: str) -> C:
        """The member whose value is `value`, or ConfigError naming `key` and the valid values."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            try:
                return cls(value)
            except ValueError:
                pass
        raise ConfigError(f"{key} cannot be {value!r}: use one of {', '.join(cls.names())}")


class ModelKind(Choice):
    """`model.kind`: the model family (`model.registry.MODELS`)."""

    SOURCE_TARGET = "source-target"  # the paper's model (joint or non-joint)
    BISK_FFN = "bisk-ffn"  # Bisk et al. 2016's End-to-End FFN (`model/baselines.py`)
    BISK_RNN = "bisk-rnn"  # and their End-to-End RNN


class Attention(Choice):
    """`model.attention` (section "Bilinear Attention Modules"; `model.attention.ATTENTION`)."""

    CNN = "cnn"
    LAST_HIDDEN = "last-hidden"
    DUAL = "dual"


class Features(Choice):
    """`model.features` (`features.FEATURE_SETS`)."""

    ALL = "all"  # coordinates + 4 corners + 4 edges + stack flag
    POSITION = "position"  # coordinates only


class TargetLoss(Choice):
    """`loss.target` (section "Inference: Sampling vs Expectation"): the training loss of the
    target, and with it how a prediction is read (`model.output.TARGET_READOUTS`)."""

    EXPECTATION = "expectation"
    SAMPLING = "sampling"


class TargetReadout(Choice):
    """`loss.readout`: how a trained model's target prediction is read (section "Inference:
    Sampling vs Expectation"; `model.output.TARGET_READOUTS`). The paper reads an expectation
    model as t_E and says the sampling model "allows us to output an interpretable single block
    as the target reference block"; which read-out its sampling numbers use it leaves open."""

    AUTO = "auto"  # the loss's own: expectation -> t_E, sampling -> r* + mu_o
    EXPECTATION = "expectation"  # t_E = E[R] + mu_o
    MOST_PROBABLE = "most-probable"  # r* + mu_o, r* the most probable reference block
    GRID = "grid"  # ours: t_E with x and z snapped to the labeled data's lattice (LABELED_GRID)


class MirrorAverage(Choice):
    """`model.mirror_average`: beyond the paper, whether a prediction also reads the world
    mirrored in x ("left" <-> "right") and averages the two readings
    (`model.output.mirror_averaged`; `model.output.SOURCE_BOTH_WAYS` says whose source)."""

    NONE = "none"  # one reading, the paper's
    EVERY = "every"  # every row's source and target from both readings
    SIDES = "sides"  # every row's target; the source only where the sentence names a side


class TargetDistance(Choice):
    """`loss.target_distance`: how far the expectation loss counts t_E from t_gt
    (`losses.expectation_loss`; beyond the paper, which squares it)."""

    SQUARED = "squared"  # the paper's L_exp = ||t_gt - t_E||^2
    EUCLIDEAN = "euclidean"  # ||t_gt - t_E||, the distance the target mean reports


class LastHiddenContext(Choice):
    """`model.last_hidden_context`: what the last-hidden module's roles read of h_m (section
    "Bilinear Attention Modules (1)"; `model.attention.LastHiddenAttention`)."""

    TANH = "tanh"  # ours: each role reads tanh(W_role h_m + b_role)
    PAPER = "paper"  # as written: the source c_i^T W_A h_m; the reference c_i^T W_A (W_R h_m + b_R)
    # with its own linear context; the offset MLP reads h_m


class ClipScope(Choice):
    """`train.clip_scope`: which gradients one norm clip spans (`ModelFamily.clip_groups`)."""

    JOINT = "joint"  # one norm over every clipped parameter of the run
    PER_MODEL = "per-model"  # each separately trained model (non-joint's two, a Bisk baseline's
    # two towers) clips its own LSTM, as two separate runs would


class PartSelection(Choice):
    """`train.part_selection`: one epoch for the whole model, or, for a model made of a source
    model and a target model (non-joint, the Bisk baselines), each part's own best epoch
    (`train.PART_SELECTION`)."""

    JOINT = "joint"
    SEPARATE = "separate"


class Precision(Choice):
    """`train.precision`: the arithmetic of the training step's forward pass (`train.PRECISIONS`;
    beyond the paper). Scoring, prediction and the weights stay float32."""

    FP32 = "fp32"  # float32 throughout (the paper's tables)
    BF16 = "bf16"  # torch.autocast to bfloat16: matrix products, convolutions and the LSTM in
    # bfloat16 (fast where the CPU has AMX or AVX512-BF16), the model's outputs and the loss float32


class AdamKernel(Choice):
    """`train.adam_kernel`: which of torch's Adam kernels makes the update (`optim.ADAM_KERNELS`;
    beyond the paper). Both compute Adam's update; they differ only in float rounding."""

    SINGLE_TENSOR = "single-tensor"  # torch.optim.Adam's numbers on a CPU (the paper's tables)
    FUSED = "fused"  # one pass over each tensor: several times faster, other rounding


class LrSchedule(Choice):
    """`train.lr_schedule`: the learning rate of each epoch (`optim.LR_SCHEDULES`; beyond the
    paper, whose Adam keeps 1e-3)."""

    CONSTANT = "constant"  # train.lr every epoch (the paper's tables)
    COSINE = "cosine"  # epoch e of E at train.lr * (1 + cos(pi e / E)) / 2 (SGDR, 2017)


class SyntheticGrammar(Choice):
    """`train.synthetic_grammar`: the templates, phrasings, descriptors and relations the
    templated training sentences are drawn from (`grammar.GRAMMARS`; beyond the paper)."""

    BASE = "base"  # the probe set's grammar: 9 descriptors, left / right / on, 4 templates
    EXTENDED = "extended"  # + more phrasings, third from an edge, rows, above / below, templates
    CAREFUL = "careful"  # + every clear block, corners, neighbours, stack tops, two spaces
    VARIED = "varied"  # the careful kinds in about twice the phrasings and templates
    COUNTED = "counted"  # the careful blocks, three and four spaces and diagonals only


class LabelSpelling(Choice):
    """`model.label_spelling`: which sentence words spell a block's label (`spelling.py`;
    beyond the paper, which has no labels)."""

    EXACT = "exact"  # the label's own words, as the vocabulary has them
    LOOSE = "loose"  # + typos, number words used as names, other names ("coke")


class TrainData(Choice):
    """`train.data`: which half of the Bisk et al. release a run trains on (`data.TRAIN_DATASETS`;
    beyond the paper, which reads the blank half only)."""

    BLANK = "blank"  # the paper's 10 blank blocks; dev (or the k-fold) selects
    LABELED = "labeled"  # digit and logo blocks, single-block moves; labeled dev selects
    BOTH = "both"  # both in one run; blank dev (or the blank k-fold) selects


class SourceLoss(Choice):
    """`loss.source` (`losses.SOURCE_LOSSES`)."""

    NLL = "nll"  # -log P(S = gold), the paper
    POSITION = "position"  # squared error of a regressed source position (the Bisk baselines)


class Selection(Choice):
    """`train.selection`: the dev score that picks the epoch (`selection.SELECTION`)."""

    COMBINED = "combined"
    SOURCE_ACC = "source_acc"
    TARGET_MEAN = "target_mean"
    DEV_LOSS = "dev_loss"  # the training objective on dev


class GlobalNoise(Choice):
    """`train.global_noise_on`: what the per-instruction shift moves (docs/deviations.md)."""

    TARGET = "target"  # the paper: only the continuous target position
    WORLD = "world"  # the blocks and the target together
    NONE = "none"


@dataclass
class ModelConfig:
    """Section "Models". `attention`, `features` and `joint` select the paper's variants."""

    kind: ModelKind = ModelKind.SOURCE_TARGET
    attention: Attention = Attention.CNN
    features: Features = Features.ALL
    # Share embeddings, LSTM, block encoder and bilinear matrices (section "Joint Training").
    joint: bool = True
    embedding_dim: int = 256  # paper: 256
    hidden_dim: int = 256  # paper: LSTM 256
    block_dim: int = 64  # paper: block embedding 64
    cnn_kernel_sizes: list[int] = field(default_factory=lambda: [3, 4, 5])  # ours (Kim 2014's)
    cnn_filters: int = 100  # ours, per kernel size (Kim 2014's)
    offset_hidden: int = 128  # ours: width of the offset MLP W_1
    dropout: float = 0.2  # paper: before and after the LSTM
    board_half_extent: float = (
        BOARD_HALF_EXTENT  # ours: metres, centre to edge (corner/edge features)
    )
    feature_scale: float = 4.0  # ours (dev): block features are metres times this
    # bisk-ffn only: one-hot word positions read (Bisk 2016's 80-id input); longer ones are cut.
    max_words: int = 80
    # Beyond the paper (docs/best.md; all off in the paper's configs):
    relation_layers: int = 0  # layers of relation-aware attention over the blocks (relational.py)
    relation_heads: int = 4
    relational_features: bool = False  # ranks, level, column height, top flag, centre distance
    count_features: bool = False  # clear table blocks beyond each block, 4 ways, one-hot 0-3+
    exclude_source: bool = (
        False  # P(R = b_i) weighed by 1 - P(S = b_i): the reference is another block
    )
    block_offset: bool = False  # the offset MLP also reads each candidate reference block
    block_labels: bool = False  # a labeled block reads its label's words and where they occur
    label_spelling: LabelSpelling = LabelSpelling.EXACT  # block_labels only: what spells a label
    # each axis (x, y, z) of the target reads its own reference: a column of one block, a row of
    # another (expectation loss only)
    axis_references: bool = False
    # at prediction and in dev scoring, the model may also read the world mirrored in x and
    # average the two readings (`MirrorAverage`); training's steps are unchanged
    mirror_average: MirrorAverage = MirrorAverage.NONE
    # last-hidden only (docs/deviations.md; docs/fidelity.md compares the two):
    last_hidden_context: LastHiddenContext = LastHiddenContext.TANH


@dataclass
class LossConfig:
    """Section "Inference: Sampling vs Expectation"."""

    target: TargetLoss = TargetLoss.EXPECTATION
    anneal: bool = True  # sampling only: expectation -> N-sample averages -> one sample
    anneal_samples: list[int] = field(default_factory=lambda: [20, 15, 10, 8, 6, 5, 4, 3, 2, 1])
    anneal_expectation_epochs: int = 8  # ours: epochs of expectation loss before sampling
    anneal_stage_epochs: int = 1  # ours: epochs per N stage
    samples: int = 8  # ours: K (reference, offset) sample pairs per instruction for REINFORCE
    offset_std: float = 1.0  # ours: sigma of the offset Gaussian, block lengths
    source_weight: float = 5.0  # ours (dev): joint loss = source_weight * L_src + L_tgt
    source: SourceLoss = SourceLoss.NLL
    # Beyond the paper: weight of -log P(R in gold references), a gold reference being a block
    # the target touches (features.gold_references); 0 leaves R latent, as in the paper.
    reference_weight: float = 0.0
    readout: TargetReadout = TargetReadout.AUTO  # how the target is read (open in the paper)
    target_distance: TargetDistance = TargetDistance.SQUARED  # the expectation loss's distance


@dataclass
class TrainConfig:
    """Section "Training Details": Adam 1e-3, clipping on the LSTM, weight decay, noise."""

    epochs: int = 20  # ours (dev: the best epochs fall between 8 and 20)
    batch_size: int = 32  # ours
    lr: float = 1e-3  # paper
    lr_schedule: LrSchedule = LrSchedule.CONSTANT  # ours: the lr of each epoch (optim.LR_SCHEDULES)
    weight_decay: float = 1e-6  # ours (paper: "weight decay for all trainable variables")
    clip_norm: float = 5.0  # ours (paper: clipping on the LSTM parameters)
    clip_scope: ClipScope = ClipScope.JOINT  # ours: what one clip spans in a two-model family
    local_noise: float = 0.1  # paper: block lengths, 2D (x, z), each block independently
    global_noise: float = 1.0  # paper: block lengths, 2D (x, z) shift
    global_noise_on: GlobalNoise = GlobalNoise.TARGET
    selection: Selection = Selection.COMBINED
    part_selection: PartSelection = PartSelection.JOINT  # two-model families: epoch per part?
    # Words seen fewer times than this in train read as the unknown word, so its embedding is
    # trained (ours; 1 keeps every train word and leaves the unknown embedding untrained).
    vocab_min_count: int = 1
    threads: int = 0  # 0: torch's default (all cores)
    precision: Precision = Precision.FP32  # ours: bf16 autocast of the forward pass
    adam_kernel: AdamKernel = AdamKernel.SINGLE_TENSOR  # ours: torch's fused Adam?
    # Beyond the paper: probability of the left/right mirror augmentation (augment.mirror_batch),
    # and templated instructions added per train world (augment.synthetic_examples).
    mirror: float = 0.0
    # Beyond the paper: probability of the z mirror of a labeled example, vertical words swapped
    # (augment.VerticalMirror); blank examples are never mirrored in z.
    mirror_vertical: float = 0.0
    # Beyond the paper: probability that a training word reads as the unknown word
    # (augment.drop_words), drawn afresh each step.
    word_dropout: float = 0.0
    synthetic: int = 0
    synthetic_grammar: SyntheticGrammar = SyntheticGrammar.BASE
    # The share of each world's templated instructions drawn from the extended grammar's kinds
    # (its descriptors and relations, read as `synthetic_grammar` reads them), the rest from the
    # other kinds; 0: drawn alike from all (`grammar.build_probes`).
    synthetic_core: float = 0.0
    # Templated instructions per train start state of the counted grammar's offsets only
    # (`grammar.COUNTED`), beside `synthetic`'s; 0 adds none.
    synthetic_counted: int = 0
    # The share of the templated instructions (`synthetic` and `synthetic_counted` together)
    # drawn afresh each epoch, the others sitting it out (`data.epoch_rows`); 1: all of them.
    synthetic_share: float = 1.0
    # The weight of a templated instruction's target terms (the expectation loss and the
    # reference loss) against a crowd sentence's 1 (`losses.Criterion`); its source term keeps
    # weight 1. 1: no weights, the unweighted means.
    synthetic_target_weight: float = 1.0
    data: TrainData = TrainData.BLANK  # beyond the paper: the blank data, the labeled, or both
    labeled_per_epoch: int = 0  # labeled instructions drawn afresh each epoch (0: all of them)
    # Beyond the paper: from this epoch on (1-based count of finished epochs; 0 = off), the
    # weights scored, selected and saved are the running mean of the end-of-epoch weights
    # (stochastic weight averaging, Izmailov et al. 2018; `selection.WeightAverage`).
    average_from: int = 0
    # Beyond the paper: start from another run's weights, not a fresh initialisation
    # (`warmstart`): a run folder, a weights file, or shipped:NAME (the weights that ship inside
    # the package, the member of this run's seed). "": a fresh model, as in the paper.
    init_from: str = ""
    # Scene-grouped k-fold inside train (docs/best.md): with folds = K > 0, the
    # train scenes of fold `fold` (`data.split_folds`) replace dev for scoring and selection,
    # and the model trains on the other K - 1 folds. 0: the paper's train/dev split.
    folds: int = 0
    fold: int = 0


@dataclass
class Config:
    """Everything one training run needs; saved as `config.yaml` in the run folder."""

    name: str = "full"
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass(frozen=True)
class Range:
    """The values a numeric setting may take: `low` to `high`, each end included unless open."""

    low: float
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def holds(self, value: float) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        low = f"above {_number(self.low)}" if self.low_open else _number(self.low)
        if self.high == math.inf:
            return low if self.low_open else f"{low} or more"
        high = f"below {_number(self.high)}" if self.high_open else _number(self.high)
        return f"{low} to {high}" if not self.low_open else f"{low} and {high}"


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


MAX_SIZE = 65536  # far above any useful width; a typo of 10**12 is refused, not allocated
_SIZE = Range(1, MAX_SIZE)
_POSITIVE = Range(0, low_open=True)
_NON_NEGATIVE = Range(0)
RANGES: dict[str, Range] = {
    "seed": Range(-(2**63), 2**64 - 1),  # what torch.manual_seed takes
    "model.embedding_dim": _SIZE,
    "model.hidden_dim": _SIZE,
    "model.block_dim": _SIZE,
    "model.cnn_kernel_sizes": Range(1, 64),  # each of them
    "model.cnn_filters": _SIZE,
    "model.offset_hidden": _SIZE,
    "model.dropout": Range(0, 1, high_open=True),
    "model.board_half_extent": _POSITIVE,
    "model.feature_scale": _POSITIVE,
    "model.max_words": Range(1, 1000),
    "loss.anneal_samples": Range(1, 1000),  # each of them
    "loss.anneal_expectation_epochs": Range(0, 100_000),
    "loss.anneal_stage_epochs": Range(1, 100_000),
    "loss.samples": Range(1, 1000),
    "loss.offset_std": _POSITIVE,
    "loss.source_weight": _NON_NEGATIVE,
    "train.epochs": Range(1, 100_000),
    "train.batch_size": Range(1, 1_000_000),
    "train.lr": _POSITIVE,
    "train.weight_decay": _NON_NEGATIVE,
    "train.clip_norm": _POSITIVE,
    "train.local_noise": _NON_NEGATIVE,
    "train.global_noise": _NON_NEGATIVE,
    "train.vocab_min_count": Range(1, 1000),
    "train.threads": Range(0, 4096),  # 0: torch's default
    "train.mirror": Range(0, 1),
    "train.mirror_vertical": Range(0, 1),
    "train.word_dropout": Range(0, 1, high_open=True),
    "train.synthetic": Range(0, 1000),
    "train.synthetic_counted": Range(0, 1000),
    "train.synthetic_core": Range(0, 1),
    "train.synthetic_share": Range(0, 1),
    "train.synthetic_target_weight": Range(0, 100),
    "train.average_from": Range(0, 100_000),
    "train.labeled_per_epoch": Range(0, 10_000_000),
    "train.folds": Range(0, 28),  # the train split has 28 scenes
    "train.fold": Range(0, 27),
}
"""Dotted key -> the values it may take; every numeric setting has one, checked when a config
loads (lists: each item, and the list must not be empty)."""


def check_ranges(cfg: Config, where: str | None = None) -> Config:
    """`cfg`, or ConfigError naming the first key out of range, its valid range and `where`
    the config came from (a file of a run folder)."""
    prefix = f"{where}: " if where else ""
    for key, allowed in RANGES.items():
        section, _, name = key.rpartition(".")
        value = getattr(getattr(cfg, section) if section else cfg, name)
        items = value if isinstance(value, list) else [value]
        if isinstance(value, list) and not value:
            raise ConfigError(f"{prefix}{key} is empty: give a list of numbers, each {allowed}")
        for item in items:
            if isinstance(item, bool) or not allowed.holds(item):
                each = "each number" if isinstance(value, list) else "it"
                raise ConfigError(f"{prefix}{key} cannot be {value!r}: {each} must be {allowed}")
    if cfg.train.folds == 1 or (cfg.train.folds and cfg.train.fold >= cfg.train.folds):
        raise ConfigError(
            f"{prefix}train.fold {cfg.train.fold} of train.folds {cfg.train.folds}: give folds "
            "0 (the paper's dev split) or 2 or more, and a fold from 0 to folds - 1"
        )
    if cfg.model.axis_references and cfg.loss.target != TargetLoss.EXPECTATION:
        raise ConfigError(
            f"{prefix}model.axis_references needs loss.target: expectation (sampling draws one "
            "reference for the whole target); set one of them"
        )
    return cfg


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


@functools.cache
def _field_types(kind: type) -> dict[str, Any]:
    """Field name -> its resolved type, for the dataclass `kind`."""
    hints = get_type_hints(kind)
    return {f.name: hints[f.name] for f in dataclasses.fields(kind)}


def _choice_fields(node: type = Config, prefix: str = "") -> dict[str, type[Choice]]:
    """Dotted key -> its enum, for every choice of the config (e.g. `model.attention`)."""
    found: dict[str, type[Choice]] = {}
    for name, kind in _field_types(node).items():
        if dataclasses.is_dataclass(kind):
            found.update(_choice_fields(kind, f"{prefix}{name}."))  # type: ignore[arg-type]
        elif isinstance(kind, type) and issubclass(kind, Choice):
            found[f"{prefix}{name}"] = kind
    return found


CHOICES = _choice_fields()
"""Dotted key -> the enum of its valid values; `--help` and the errors list them from here."""


def choices_help() -> str:
    """One line per choice, `key: a | b | c`, for `--help`."""
    return "; ".join(f"{key}: {' | '.join(kind.names())}" for key, kind in CHOICES.items())


def _parse_choices(values: Any, where: str, prefix: str = "") -> Any:
    """`values` (plain YAML data) with each choice's string replaced by its enum member; an
    unknown value is a ConfigError naming `where`, the key and the valid values. OmegaConf
    itself would match enum *names* (`LAST_HIDDEN`), not the values the files hold."""
    if not isinstance(values, dict):
        return values
    parsed = {}
    for key, value in values.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            parsed[key] = _parse_choices(value, where, f"{dotted}.")
        elif dotted in CHOICES:
            try:
                parsed[key] = CHOICES[dotted].parse(value, dotted)
            except ConfigError as err:
                raise ConfigError(f"{where}: {err}") from None
        else:
            parsed[key] = value
    return parsed


def _merge(base: Any, other: Any, where: str) -> Any:
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if not isinstance(other, dict):
        other = OmegaConf.to_container(other) if OmegaConf.is_config(other) else other
    other = _parse_choices(other, where)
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
    from omegaconf import DictConfig, OmegaConf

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
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to be a config") from None
    except Exception as err:  # yaml errors come in many types
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(err).split())})") from None
    if not isinstance(from_file, DictConfig):
        raise ConfigError(
            f"{path}: a config file is a mapping of sections to settings "
            f"(e.g. 'train: {{epochs: 10}}'), not a {type(from_file).__name__.removesuffix('Config').lower()}"
        )
    cfg = _merge(schema, from_file, str(path))
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set takes key=value, got '{item}'")
        key = item.split("=", 1)[0].strip()
        if key not in valid_keys():
            raise ConfigError(
                f"unknown key '{key}' in --set. Valid keys: {', '.join(valid_keys())}"
            )
        try:
            dotted = OmegaConf.from_dotlist([item])
        except Exception as err:  # the value is parsed as YAML, whose errors come in many types
            reason = " ".join(str(err).split())
            raise ConfigError(f"--set {item}: the value is not valid YAML ({reason})") from None
        cfg = _merge(cfg, dotted, f"--set {item}")
    return check_ranges(_to_object(cfg, str(path)))


def _to_object(cfg: Any, where: str) -> Config:
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        return OmegaConf.to_object(cfg)  # type: ignore[return-value]
    except OmegaConfBaseException as err:  # e.g. an interpolation that cannot be resolved
        reason = str(getattr(err, "msg", err)).splitlines()[0]
        raise ConfigError(f"{where}: {reason}") from None


def _plain(value: Any) -> Any:
    if isinstance(value, Choice):
        return str(value.value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """Plain dict of plain types, choices as their strings (for YAML, checkpoints, provenance)."""
    return _plain(dataclasses.asdict(cfg))


def _interpolation(values: Any, prefix: str = "") -> str | None:
    """The dotted key of the first string holding `${` (an OmegaConf interpolation), or None."""
    if isinstance(values, dict):
        for key, value in values.items():
            found = _interpolation(value, f"{prefix}{key}.")
            if found:
                return found
    elif isinstance(values, list):
        for i, value in enumerate(values):
            found = _interpolation(value, f"{prefix}{i}.")
            if found:
                return found
    elif isinstance(values, str) and "${" in values:
        return prefix.rstrip(".") or "the config"
    return None


def config_from_dict(values: Any, where: str = "saved config") -> Config:
    """Inverse of `config_to_dict`, strict about keys, for configs read from run folders (which
    users download and share): plain values only. A string holding `${` is refused before
    OmegaConf sees it, so an interpolation (`${oc.env:SECRET}`) is never resolved."""
    if not isinstance(values, dict):
        raise ConfigError(
            f"{where}: a config is a mapping of sections, not {type(values).__name__}"
        )
    key = _interpolation(values)
    if key is not None:
        raise ConfigError(
            f"{where}: {key} holds '${{' (an OmegaConf interpolation); a saved config holds "
            "plain values only"
        )
    cfg = _exact_config(Config, _parse_choices(values, where))
    if cfg is None:  # some value needs OmegaConf's conversion (1 -> 1.0), or is refused by it
        from omegaconf import OmegaConf

        cfg = _to_object(_merge(OmegaConf.structured(Config), values, where), where)
    return check_ranges(cfg, where)


def _exact_config(kind: type[D], values: Any) -> D | None:
    """The dataclass `kind` built from `values` when every key is one of its fields and every
    value already has its field's type exactly (what `config_to_dict` writes, choices parsed to
    their members); missing keys take their defaults, as in OmegaConf's merge. None for anything
    else: OmegaConf then converts it or refuses it, with its own messages."""
    if not isinstance(values, dict):
        return None
    hints = _field_types(cast(type, kind))  # type[D]: hashable, which mypy cannot see
    if not set(values) <= set(hints):
        return None
    settings: dict[str, Any] = {}
    for key, value in values.items():
        wanted = hints[key]
        if dataclasses.is_dataclass(wanted):
            value = _exact_config(wanted, value)  # type: ignore[arg-type]
            if value is None:
                return None
        elif get_origin(wanted) is list:
            (item,) = get_args(wanted)
            if type(value) is not list or any(type(v) is not item for v in value):
                return None
            value = list(value)
        elif type(value) is not wanted:  # bool is not int, a Choice member is not str
            return None
        settings[key] = value
    return kind(**settings)


def config_yaml(cfg: Config) -> str:
    """The text of a run folder's `config.yaml`: the plain dict, choices as their strings."""
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(OmegaConf.create(config_to_dict(cfg)))


def save_config(cfg: Config, path: Path) -> None:
    """`config.yaml` of a run folder: the plain dict, so choices are written as their strings."""
    write_file(path, config_yaml(cfg))
