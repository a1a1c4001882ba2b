"""Load trained runs and predict: one run or an ensemble of several.

Section "Inference: Sampling vs Expectation". The expectation model predicts t_E = E[R] + mu_o;
the sampling model reports one interpretable reference, the most probable block r*, and predicts
r* + mu_o. The source is argmax P(S). Either read-out may be asked for at prediction time
(`readout`); by default each run is read by its own (`loss.readout`).

After the model, the raw target is placed (`blockmover.placement`): moved to the nearest pose a
block can occupy in the start world without the predicted source. `target` stays the raw one (the
paper's metrics are on it); `placed_target` is beside it.

Ensembles (section "Final Test Results", 8-model ensembles): source probabilities and reference
probabilities are averaged over members; the target is the mean of the members' targets (chosen
on dev against the alternative of re-deriving it from the averaged distributions; docs/deviations.md), or
their elementwise median (`combine="median"`); `blockmover reproduce` picks between the two on dev.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn
from torch.overrides import TorchFunctionMode

from blockmover.checkpoint import (
    BEST,
    LAST,
    damaged_weights,
    load_weights,
    read_header,
    shipped_members,
    shipped_weights,
)
from blockmover.config import Config, ConfigError, MirrorAverage, TargetReadout, config_from_dict
from blockmover.constants import BLOCK_LENGTH, TABLE_Y
from blockmover.data import CHUNK, Batch, Vocab, length_sorted_chunks, mirror_table
from blockmover.errors import InputError, RunError
from blockmover.model import ModelFamily, build_model
from blockmover.model.attention import fuse_for_prediction
from blockmover.model.output import forward, on_grid, outputs_of, predicted_target, readout_of
from blockmover.placement import place, without_source

__all__ = [
    "COMBINES",
    "MIRROR_AVERAGES",
    "READOUTS",
    "Prediction",
    "RunError",
    "TrainedModel",
    "length_sorted_chunks",
    "load_run",
    "mirror_average_choice",
    "outputs_of",
    "predict",
    "predicted_target",
    "read_both_ways",
    "readout_choice",
    "run_model",
]


@dataclass
class TrainedModel:
    """One trained run: its config, vocabulary and model (in eval mode)."""

    run_dir: Path
    config: Config
    vocab: Vocab
    model: ModelFamily
    epoch: int
    # (V,) each word's left/right mirror image when the run reads worlds both ways
    # (`model.mirror_average`), else None
    mirror_ids: torch.Tensor | None = field(init=False)

    def __post_init__(self) -> None:
        mirrored = self.config.model.mirror_average != MirrorAverage.NONE
        self.mirror_ids = torch.tensor(mirror_table(self.vocab.words)) if mirrored else None


SHIPPED_WEIGHTS = {"blank": "best", "labeled": "labeled"}
"""Dataset -> the folder under `weights/` of the weights that read its worlds when no run
folder is given: `best` (v14: seeds 0, 1 and 2 of the `best` config as one model, an ensemble;
docs/best.md) and, for labeled worlds, `labeled` (seeds 0, 1 and 2 of the `labeled` config, as
one model; docs/labeled.md). An install without `labeled` reads labeled worlds with `best`,
which reads both kinds."""


def shipped_runs(dataset: str = "blank") -> list[Path]:
    """The run folders of the weights that ship inside the package for `dataset`'s worlds
    (`SHIPPED_WEIGHTS`), one per member (`weights/NAME/seed-S/`, in seed order): what
    `blockmover.load()`, `predict`, `evaluate` and `serve` use without a run folder. Several
    members are an ensemble, read as every ensemble is (`predict`)."""
    runs = shipped_members(SHIPPED_WEIGHTS.get(dataset, "best"))
    if dataset != "blank" and not runs:
        runs = shipped_members(SHIPPED_WEIGHTS["blank"])
    if not runs:
        folder = shipped_weights() / SHIPPED_WEIGHTS["blank"] / "seed-0"
        raise RunError(
            f"this install has no shipped weights ({folder / BEST} is missing): give a run folder "
            "trained with `blockmover train --config best --out RUN`"
        )
    return runs


def load_run(
    run_dir: str | Path, device: str | torch.device = "cpu", which: str = "best"
) -> TrainedModel:
    """Read `best.safetensors` (or `last`) of a run folder; no code is executed."""
    run_dir = Path(run_dir)
    path = run_dir / (BEST if which == "best" else LAST)
    if not path.exists():
        hint = "it has no finished epoch yet" if run_dir.is_dir() else "the folder does not exist"
        raise RunError(
            f"{run_dir} is not a trained run ({hint}): train one with `blockmover train --out {run_dir}`"
        )
    shapes, meta = read_header(path)
    cfg, vocab, epoch = _metadata(path, meta)
    # The config's shapes against the tensors' before anything is allocated: the skeleton is
    # built on the meta device, which holds shapes only.
    with torch.device("meta"), _ShapesOnly():
        skeleton = build_model(cfg.model, len(vocab))
    expected = {k: tuple(v.shape) for k, v in skeleton.state_dict().items()}
    _check_shapes(path, expected, shapes)
    state, _ = load_weights(path)
    model = _allocated(skeleton, lambda: build_model(cfg.model, len(vocab)))
    try:
        model.load_state_dict(state)
    except RuntimeError as err:  # dtypes, or anything the shape check let through
        raise damaged_weights(path, str(err).strip().splitlines()[0][:160]) from None
    model.to(device)
    model.eval()
    # Prediction's faster kernels: the same answers in other float rounding.
    fuse_for_prediction(cast(nn.Module, model))
    return TrainedModel(run_dir, cfg, vocab, model, epoch)


def _allocated(skeleton: ModelFamily, build: Callable[[], ModelFamily]) -> ModelFamily:
    """The skeleton with real, uninitialised tensors, for load_state_dict to fill; `build()`,
    a freshly initialised model, if the skeleton holds a tensor its state dict does not (a
    non-persistent buffer, which loading would leave unset).

    Building the model again would draw its random initialisation (about 50 ms, and numbers
    from torch's global generator) only for loading to overwrite all of it. torch.empty, not
    Module.to_empty: empty_like of a meta tensor runs torch._refs, which imports sympy (0.5 s)."""
    module = cast(nn.Module, skeleton)
    tensors = {name for name, _ in module.named_parameters()}
    tensors |= {name for name, _ in module.named_buffers()}
    if not tensors <= set(module.state_dict()):
        return build()
    return cast(ModelFamily, module._apply(lambda t: torch.empty(t.shape, dtype=t.dtype)))


class _ShapesOnly(TorchFunctionMode):
    """Skips `normal_` (nn.Embedding's initialiser) while a skeleton is built on the meta device.

    On meta tensors `normal_` runs through torch._refs, whose first use imports torch._dynamo:
    about 1 s of `blockmover.load()`, more than the rest of loading. A
    skeleton's values are never read, and meta tensors draw no random numbers, so nothing else
    changes."""

    def __torch_function__(
        self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None
    ) -> Any:
        kwargs = kwargs or {}
        if func in (nn.init.normal_, torch.Tensor.normal_):
            return args[0] if args else kwargs["tensor"]  # the tensor, left as it is
        return func(*args, **kwargs)


def _metadata(path: Path, meta: dict[str, Any]) -> tuple[Config, Vocab, int]:
    """The config, vocabulary and epoch a weights file carries, checked (they are untrusted)."""
    missing = [k for k in ("config", "vocab") if k not in meta]
    if missing:
        raise damaged_weights(path, f"its metadata has no {' or '.join(missing)}")
    try:
        cfg = config_from_dict(meta["config"], where=f"the config in {path}")
    except ConfigError as err:
        raise damaged_weights(path, str(err)) from None
    words = meta["vocab"]
    if not isinstance(words, list) or not words or not all(isinstance(w, str) for w in words):
        raise damaged_weights(path, "its vocabulary is not a list of words")
    epoch = meta.get("epoch", -1)
    if isinstance(epoch, bool) or not isinstance(epoch, int):
        raise damaged_weights(path, f"its epoch is {epoch!r}, not a whole number")
    try:
        vocab = Vocab(words, cfg.model.label_spelling)
    except (ValueError, TypeError, KeyError) as err:
        raise damaged_weights(path, f"its vocabulary cannot be used ({err})") from None
    return cfg, vocab, epoch


def _check_shapes(
    path: Path, expected: dict[str, tuple[int, ...]], found: dict[str, tuple[int, ...]]
) -> None:
    """CheckpointError unless the file has exactly the tensors, of exactly the shapes, that
    its config's model has."""
    missing = sorted(set(expected) - set(found))
    extra = sorted(set(found) - set(expected))
    if missing or extra:
        what = [f"no tensor {missing[0]}"] if missing else []
        what += [f"an unexpected tensor {extra[0]}"] if extra else []
        raise damaged_weights(path, f"its config does not match its tensors: {', '.join(what)}")
    for name, shape in expected.items():
        if found[name] != shape:
            raise damaged_weights(
                path,
                f"its config does not match its tensors: {name} has shape "
                f"{list(found[name])}, the config's model needs {list(shape)}",
            )


@dataclass
class Prediction:
    """Arrays for a batch; positions in metres."""

    source: np.ndarray  # (B,)
    source_probs: np.ndarray  # (B, N)
    reference: np.ndarray  # (B,)
    reference_probs: np.ndarray  # (B, N)
    offset: np.ndarray  # (B, 3)
    target: np.ndarray  # (B, 3): the raw target, the model's read-out
    placed_target: np.ndarray  # (B, 3): the target placed (`blockmover.placement.place`)
    source_word_weights: np.ndarray | None = None  # (B, L) for the predicted source
    reference_word_weights: np.ndarray | None = None  # (B, L) for the predicted reference


READOUTS = tuple(readout.value for readout in TargetReadout if readout != TargetReadout.AUTO)
"""The read-outs a prediction may ask for instead of the run's own."""


def readout_choice(readout: str | TargetReadout | None) -> TargetReadout | None:
    """A read-out asked for at prediction time, checked: None (each run's own `loss.readout`),
    `expectation`, `most-probable` or `grid`; anything else is an InputError naming them."""
    if readout is None:
        return None
    if str(readout) not in READOUTS:
        raise InputError(
            f"the read-out cannot be {str(readout)!r}: use one of {', '.join(READOUTS)} "
            "(or none, for the run's own)"
        )
    return TargetReadout(str(readout))


MIRROR_AVERAGES = tuple(choice.value for choice in MirrorAverage)
"""The ways a prediction may read each world instead of the run's own `model.mirror_average`."""


def mirror_average_choice(choice: str | MirrorAverage | None) -> MirrorAverage | None:
    """A `model.mirror_average` asked for at prediction time, checked: None (each run's own),
    `none`, `every` or `sides`; anything else is an InputError naming them."""
    if choice is None:
        return None
    if str(choice) not in MIRROR_AVERAGES:
        raise InputError(
            f"the mirror average cannot be {str(choice)!r}: use one of "
            f"{', '.join(MIRROR_AVERAGES)} (or leave it out, for the run's own)"
        )
    return MirrorAverage(str(choice))


def read_both_ways(member: TrainedModel, choice: MirrorAverage | None) -> TrainedModel:
    """The member reading each world as `choice` says (`model.mirror_average`; None: as its run
    does). The weights are shared, not copied; only the prediction's arithmetic changes."""
    if choice is None or choice == member.config.model.mirror_average:
        return member
    model_config = replace(member.config.model, mirror_average=choice)
    return replace(member, config=replace(member.config, model=model_config))


def member_readout(member: TrainedModel, readout: TargetReadout | None = None) -> TargetReadout:
    """The read-out a member's target is taken by: the one asked for, else its run's own."""
    return readout if readout is not None else readout_of(member.config.loss)


@torch.inference_mode()
def run_model(
    member: TrainedModel, batch: Batch, readout: TargetReadout | None = None
) -> dict[str, torch.Tensor]:
    """One member's outputs on a batch already on the right device (inference mode: no
    autograd bookkeeping at all, the same arithmetic as no_grad), its target read by `readout`
    (None: the run's own); the world read both ways when its run says so
    (`model.mirror_average`)."""
    out = forward(member.model, batch, member.mirror_ids, member.config.model.mirror_average)
    return outputs_of(out, member_readout(member, readout))


def _per_block(weights: torch.Tensor, chosen: torch.Tensor) -> np.ndarray:
    return weights[torch.arange(len(chosen)), chosen].cpu().numpy()  # (B, L)


COMBINES = ("mean", "median")


def predict(
    members: list[TrainedModel],
    batch: Batch,
    chunk: int = CHUNK,
    combine: str = "mean",
    readout: str | TargetReadout | None = None,
    table_y: float = TABLE_Y,
) -> Prediction:
    """Predictions of one model or the ensemble of several, over a whole batch.

    Probabilities and offsets are averaged over members; the target is the members' mean, or with
    `combine="median"` their elementwise median (the mean of the two middle values for an even
    number of members). Each member's target is read by `readout` (`expectation`,
    `most-probable` or `grid`; None: its run's own). An ensemble whose members all read `grid`
    combines their t_E and moves that to the lattice (`model.output.on_grid`), so that its
    target lies on the lattice as each member's does. The placed target stands in the batch's
    world without the predicted source, on a table at height `table_y` (metres).
    """
    if not members:
        raise RunError("no run folder given")
    if combine not in COMBINES:
        raise InputError(f"combine cannot be {combine!r}: use one of {', '.join(COMBINES)}")
    chosen = readout_choice(readout)
    with torch.inference_mode():
        fields = _predict(members, batch, chunk, combine, chosen)
    blocks = without_source(batch.block_mask.cpu().numpy(), fields["source"])  # (B, N)
    placed = place(batch.world.cpu().numpy(), blocks, fields["target"], table_y)  # (B, 3)
    return Prediction(**fields, placed_target=placed)


def _predict(
    members: list[TrainedModel],
    batch: Batch,
    chunk: int,
    combine: str,
    readout: TargetReadout | None,
) -> dict[str, Any]:
    """The model's fields of a Prediction (all but the placed target), in the batch's order."""
    device = next(members[0].model.parameters()).device
    # Every member on the lattice: their t_E combined, then snapped (not the mean of snaps).
    snap = len(members) > 1 and all(
        member_readout(m, readout) == TargetReadout.GRID for m in members
    )
    asked = TargetReadout.EXPECTATION if snap else readout
    # A batch of at most one chunk runs in its own order: nothing to sort, nothing to unsort.
    whole = len(batch.lengths) <= chunk
    everything = [torch.arange(len(batch.lengths))]
    chunks = everything if whole else length_sorted_chunks(batch.lengths, chunk)
    parts = []
    for rows in chunks:
        sub = batch.index(rows).to(device)
        outs = [run_model(m, sub, asked) for m in members]
        if len(outs) == 1:  # the mean of one is itself (and costs a copy per output)
            mean = {k: v for k, v in outs[0].items() if "word" not in k}
        else:
            mean = {
                k: torch.stack([o[k] for o in outs]).mean(0) for k in outs[0] if "word" not in k
            }
        if combine == "median":
            mean["target"] = torch.stack([o["target"] for o in outs]).quantile(0.5, dim=0)
        if snap:
            mean["target"] = on_grid(mean["target"])  # (B, 3)
        source, reference = mean["source_probs"].argmax(-1), mean["reference_probs"].argmax(-1)
        words = {}
        if "source_word_weights" in outs[0]:
            words = {
                "source_word_weights": _per_block(outs[0]["source_word_weights"], source),
                "reference_word_weights": _per_block(outs[0]["reference_word_weights"], reference),
            }
        parts.append(
            {
                "source": source.cpu().numpy(),
                "source_probs": mean["source_probs"].cpu().numpy(),
                "reference": reference.cpu().numpy(),
                "reference_probs": mean["reference_probs"].cpu().numpy(),
                "offset": mean["offset"].cpu().numpy() * BLOCK_LENGTH,
                "target": mean["target"].cpu().numpy() * BLOCK_LENGTH,
                **words,
            }
        )
    if whole:
        return parts[0]
    unsort = torch.argsort(torch.cat(chunks)).numpy()
    length = batch.words.shape[1]

    def gather(field: str) -> np.ndarray:
        values = [p[field] for p in parts]
        if field.endswith("word_weights"):  # (B, L_chunk) -> (B, L)
            values = [np.pad(v, ((0, 0), (0, length - v.shape[1]))) for v in values]
        return np.concatenate(values)[unsort]

    return {field: gather(field) for field in parts[0]}  # the word weights only when given
