"""What every model family returns and meets, below all of them: `ModelOutput`, the
`ModelFamily` contract, the shared initialisation, and how a prediction reads an output.

Positions and offsets are in block lengths throughout.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any, Protocol

import torch
from torch import nn

from blockmover.config import LossConfig, MirrorAverage, TargetLoss, TargetReadout
from blockmover.constants import BLOCK_LENGTH, LABELED_GRID
from blockmover.data import CHUNK

if TYPE_CHECKING:
    from blockmover.data import Batch


@dataclass
class ModelOutput:
    """Named outputs of a model. Every model's own output is whole; a SourceTargetModel asked for
    a subset of its attention roles (non-joint training) leaves the other roles' outputs None.
    Read a field that may be None through `need`, which says which one is missing."""

    source_logits: torch.Tensor | None  # (B, N), padded blocks at -1e9
    reference_logits: torch.Tensor | None  # (B, N)
    offset_mean: torch.Tensor | None  # (B, 3): mu_o
    block_positions: torch.Tensor  # (B, N, 3): the blocks, the values R takes
    offset_sentence: torch.Tensor | None  # (B, D_s): what the offset MLP read (REINFORCE baseline)
    source_word_weights: torch.Tensor | None = None  # (B, N, L), dual attention only
    reference_word_weights: torch.Tensor | None = None
    source_position: torch.Tensor | None = None  # (B, 3): a regressed source position (baselines)
    # (B, N, 3): P(R^d = b_i) of each target axis d before the softmax over blocks
    # (`model.axis_references`); None: one reference for every axis
    axis_reference_logits: torch.Tensor | None = None

    def need(self, name: str) -> torch.Tensor:
        """The field `name`, which must be present."""
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"this model output has no {name} (its role was not asked for)")
        return value

    def float(self) -> ModelOutput:
        """The same outputs in float32 (a bfloat16 forward pass's, `train.PRECISIONS`)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(
            self,
            **{k: v.float() for k, v in values.items() if v is not None and v.is_floating_point()},
        )

    def rows(self, rows: slice) -> ModelOutput:
        """The outputs of some rows of the batch (every field's first axis is the batch's)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(self, **{k: v[rows] for k, v in values.items() if v is not None})

    @property
    def source_probs(self) -> torch.Tensor:
        return torch.softmax(self.need("source_logits"), dim=-1)  # (B, N)

    @property
    def reference_probs(self) -> torch.Tensor:
        return torch.softmax(self.need("reference_logits"), dim=-1)  # (B, N)

    @property
    def axis_reference_probs(self) -> torch.Tensor:
        """P(R^d = b_i) (B, N, 3), the reference each axis d of the target reads: the one
        reference distribution on every axis unless the model has its own per axis."""
        if self.axis_reference_logits is None:
            return self.reference_probs[:, :, None].expand_as(self.block_positions)  # (B, N, 3)
        return torch.softmax(self.axis_reference_logits, dim=1)  # (B, N, 3)

    @property
    def expected_reference(self) -> torch.Tensor:
        """E[R] = sum_i P(R = b_i) b_i, axis by axis: (B, 3)."""
        if self.axis_reference_logits is None:  # the paper's one product, its rounding kept
            return torch.einsum("bn,bnd->bd", self.reference_probs, self.block_positions)
        return torch.einsum("bnd,bnd->bd", self.axis_reference_probs, self.block_positions)

    @property
    def expected_target(self) -> torch.Tensor:
        """t_E = E[R] + E[O]: (B, 3)."""
        return self.expected_reference + self.need("offset_mean")


class ModelFamily(Protocol):
    """The contract of every `model.kind` (an nn.Module; `model.registry.MODELS` builds them).

    forward: words (B, L) ids (0 pads), lengths (B,), world (B, N, 3) metres, block_mask (B, N),
    optional labels (B, N, K) block label word ids (None: blank blocks) and spelled (B, N, L),
    the words that spell them (None: the words whose ids are the label's) -> a whole
    ModelOutput. `sentence_dim` is D_s of `offset_sentence`, which sizes the REINFORCE
    baseline; `clip_groups` are the parameters gradient clipping applies to, one group per
    separately trained model; `parts` names a two-model family's source and target models (empty
    for a model trained as one).
    """

    sentence_dim: int

    def __call__(
        self,
        words: torch.Tensor,
        lengths: torch.Tensor,
        world: torch.Tensor,
        block_mask: torch.Tensor,
        labels: torch.Tensor | None = None,
        spelled: torch.Tensor | None = None,
    ) -> ModelOutput: ...

    def clip_groups(self) -> list[list[nn.Parameter]]: ...

    def parts(self) -> dict[str, nn.Module]: ...

    # The nn.Module methods the trainer and the loaders use.
    def parameters(self, recurse: bool = True) -> Iterator[nn.Parameter]: ...

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]: ...

    def load_state_dict(self, *args: Any, **kwargs: Any) -> Any: ...

    def to(self, *args: Any, **kwargs: Any) -> Any: ...

    def train(self, mode: bool = True) -> Any: ...

    def eval(self) -> Any: ...


def forward(
    model: ModelFamily,
    batch: Batch,
    mirror_ids: torch.Tensor | None = None,
    average: MirrorAverage = MirrorAverage.EVERY,
) -> ModelOutput:
    """The model on a Batch's inputs: its words, lengths, world, block mask, block labels and
    the words that spell them. With `mirror_ids` (V,), each word's left/right mirror image
    (`data.mirror_table`), the model also reads the batch mirrored in x and the two readings
    are averaged (`mirror_averaged`), the source where `average` says (`SOURCE_BOTH_WAYS`;
    `model.mirror_average`, beyond the paper); in one pass over both for a batch of at most
    half `ONE_PASS_ROWS` rows, else in two."""
    if mirror_ids is None or average == MirrorAverage.NONE:
        return _read(model, batch)
    words = mirror_ids.to(batch.words.device)[batch.words]  # (B, L): each word's mirror image
    flip = torch.ones(len(batch), dtype=torch.bool, device=batch.words.device)  # (B,)
    mirrored = batch.mirrored(flip, words)
    size = len(batch)
    if 2 * size <= ONE_PASS_ROWS:  # the batch and its mirror image in one pass
        pair = _read(model, batch.stacked(mirrored))  # (2B, ...)
        out, other = pair.rows(slice(0, size)), pair.rows(slice(size, None))
    else:
        out, other = _read(model, batch), _read(model, mirrored)
    both = mirror_averaged(out, other)
    if out.source_logits is None or both.source_logits is None:
        return both
    rows = SOURCE_BOTH_WAYS[MirrorAverage(average)](batch.words, words)  # (B,)
    return replace(
        both, source_logits=torch.where(rows[:, None], both.source_logits, out.source_logits)
    )


def _read(model: ModelFamily, batch: Batch) -> ModelOutput:
    """One reading: the model on the batch's inputs."""
    return model(
        batch.words,
        batch.lengths,
        batch.world,
        batch.block_mask,
        batch.labels,
        spelled=batch.spelled,
    )


ONE_PASS_ROWS = CHUNK
"""The most rows one pass reads both ways at once (`forward` with `mirror_ids`): a batch of at
most half as many instructions runs with its mirror image stacked below it, one pass over both
(one instruction at a time, the server, the API: the model's fixed cost per pass is paid once);
a larger one runs as two passes, so `predict`'s and dev scoring's chunks of `data.CHUNK` rows
stay at that many rows a pass, the size that keeps a chunk's maps in cache. The two ways round
differently (products blocked differently), never more: `tests/test_mirror_average.py` holds
them to the same sources and targets within 1e-4 m on dev."""


SOURCE_BOTH_WAYS: dict[MirrorAverage, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {
    MirrorAverage.EVERY: lambda words, mirrored: torch.ones_like(words[:, 0], dtype=torch.bool),
    MirrorAverage.SIDES: lambda words, mirrored: (mirrored != words).any(1),
}
"""`model.mirror_average` -> the rows (B,) whose source is read both ways, from the sentence's
words (B, L) and their mirror images; the other rows' source is the first reading's. `sides`:
the sentences that name a side ("left", "rightmost", "east", "northwest", or a word whose mirror
image is not in the vocabulary). A sentence that names none may still mean one: "the first block
in the sixth row" counts from the left, which the mirrored world turns around
(research/best-v9-rule.md). Every row's target is read both ways."""


def mirror_averaged(output: ModelOutput, mirrored: ModelOutput) -> ModelOutput:
    """One reading of a world from two: `output`, the model's on the world as given, and
    `mirrored`, its reading of the same world mirrored in x (x -> -x, "left" <-> "right").

    Beyond the paper (`model.mirror_average`; the model trained with `train.mirror`, which makes
    the mirrored example another true one). As an ensemble of two: the source and reference
    probabilities are the two readings' mean (block i is block i in both worlds; the logits
    returned are the log of that mean), the offset is their mean with the mirrored one's x
    negated back, and positions are the world's as given, so an expectation target is the mean
    of the two targets and any read-out is taken of the mean. Word weights and the offset
    sentence are the first reading's."""
    back = torch.tensor([-1.0, 1.0, 1.0], device=output.block_positions.device)  # (3,)

    def mean_logits(
        a: torch.Tensor | None, b: torch.Tensor | None, dim: int
    ) -> torch.Tensor | None:
        if a is None or b is None:
            return None
        pair = torch.stack([a.log_softmax(dim), b.log_softmax(dim)])  # (2, B, N[, 3])
        return torch.logsumexp(pair, dim=0) - math.log(2.0)  # log of the mean probability

    def mean_position(a: torch.Tensor | None, b: torch.Tensor | None) -> torch.Tensor | None:
        return None if a is None or b is None else (a + b * back) / 2  # (B, 3)

    return replace(
        output,
        source_logits=mean_logits(output.source_logits, mirrored.source_logits, -1),
        reference_logits=mean_logits(output.reference_logits, mirrored.reference_logits, -1),
        axis_reference_logits=mean_logits(
            output.axis_reference_logits, mirrored.axis_reference_logits, 1
        ),
        offset_mean=mean_position(output.offset_mean, mirrored.offset_mean),
        source_position=mean_position(output.source_position, mirrored.source_position),
    )


def xavier_init(module: nn.Module) -> None:
    """Xavier-uniform on every weight matrix (embedding, LSTM, convolutions, linears), zero biases.

    The paper uses "a generalized Xavier initialization"; the LSTM's forget-gate bias is set to 1
    (ours), the usual way to keep early gradients flowing through time.
    """
    for name, param in module.named_parameters():
        if param.dim() >= 2:
            nn.init.xavier_uniform_(param)
        elif "bias" in name:
            nn.init.zeros_(param)
            if "lstm" in name and "bias_ih" in name:
                hidden = param.shape[0] // 4
                param.data[hidden : 2 * hidden] = 1.0


def expected_target(output: ModelOutput) -> torch.Tensor:
    """The expectation model's prediction t_E = E[R] + mu_o: (B, 3) block lengths."""
    return output.expected_target


def most_probable_reference_target(output: ModelOutput) -> torch.Tensor:
    """The sampling model's prediction r* + mu_o, r* the most probable reference: (B, 3); each
    axis from its own most probable reference where the model has one per axis."""
    chosen = output.axis_reference_probs.argmax(1, keepdim=True)  # (B, 1, 3)
    reference = output.block_positions.gather(1, chosen)[:, 0]  # (B, 3)
    return reference + output.need("offset_mean")


def grid_target(output: ModelOutput) -> torch.Tensor:
    """t_E with x and z moved to the nearest point of the labeled data's lattice: (B, 3).

    Beyond the paper, and meant for labeled worlds: every target of the labeled data's single-block
    moves lies on the lattice of `constants.LABELED_GRID` (1/6 m, 1.09 block lengths), so where
    t_E is within half a step of the gold target on both axes the snapped target is exact, and
    where it is not, the snap moves it by at most 0.77 block lengths. y stays t_E's. Blank worlds
    have no lattice: there it only rounds. An ensemble read so snaps its members' combined t_E
    (`on_grid`, `predict.predict`), so its target lies on the lattice too."""
    return on_grid(output.expected_target)


def on_grid(target: torch.Tensor) -> torch.Tensor:
    """(B, 3) targets in block lengths with x and z moved to the nearest lattice point."""
    step = LABELED_GRID / BLOCK_LENGTH  # block lengths
    snapped = torch.round(target / step) * step  # (B, 3)
    return torch.stack([snapped[:, 0], target[:, 1], snapped[:, 2]], dim=1)  # (B, 3)


TARGET_READOUTS: dict[TargetReadout, Callable[[ModelOutput], torch.Tensor]] = {
    TargetReadout.EXPECTATION: expected_target,
    TargetReadout.MOST_PROBABLE: most_probable_reference_target,
    TargetReadout.GRID: grid_target,
}
"""`loss.readout` -> how the target is read from a model's output (section "Inference");
`auto` is the loss's own read-out (`LOSS_READOUTS`)."""

LOSS_READOUTS: dict[TargetLoss, TargetReadout] = {
    TargetLoss.EXPECTATION: TargetReadout.EXPECTATION,
    TargetLoss.SAMPLING: TargetReadout.MOST_PROBABLE,  # "a single block as the target reference"
}
"""`loss.target` -> the read-out of a model trained with it (`loss.readout: auto`)."""


def readout_of(loss: LossConfig) -> TargetReadout:
    """The read-out a run's loss config asks for, `auto` resolved through its target loss."""
    if loss.readout == TargetReadout.AUTO:
        return LOSS_READOUTS[TargetLoss(loss.target)]
    return TargetReadout(loss.readout)


def predicted_target(output: ModelOutput, mode: TargetReadout | TargetLoss | str) -> torch.Tensor:
    """(B, 3) block lengths by a read-out, or by a target loss's own read-out: t_E for
    expectation models, r* + mu_o for sampling models."""
    if mode in {str(loss) for loss in TargetLoss}:
        mode = LOSS_READOUTS[TargetLoss(mode)]
    return TARGET_READOUTS[TargetReadout(mode)](output)


def outputs_of(out: ModelOutput, mode: TargetReadout | TargetLoss | str) -> dict[str, torch.Tensor]:
    """What a prediction reads of a model's output (train's dev scoring and predict share it)."""
    result = {
        "source_probs": out.source_probs,
        "reference_probs": out.reference_probs,
        "offset": out.need("offset_mean"),
        "target": predicted_target(out, mode),
    }
    if out.source_word_weights is not None:
        result["source_word_weights"] = out.source_word_weights
        result["reference_word_weights"] = out.need("reference_word_weights")
    return result
