"""Epoch selection on dev and weight averaging: which weights a run keeps as `best`.

After every epoch the trainer scores dev (`score_split`) and keeps the epoch whose
`train.selection` score is lowest (never test). A two-model family may choose each part's epoch
on its own (`train.part_selection: separate`, `PartChoice`), and the weights scored may be the
running mean of the end-of-epoch weights (`train.average_from`, `WeightAverage`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn

from blockmover.checkpoint import load_weights
from blockmover.config import Config, PartSelection, Selection
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import Batch, length_sorted_chunks
from blockmover.features import gold_references
from blockmover.losses import Criterion, Stage
from blockmover.metrics import compute_metrics
from blockmover.model import ModelFamily
from blockmover.model.output import forward, outputs_of, readout_of

__all__ = [
    "PART_SCORES",
    "PART_SELECTION",
    "SELECTION",
    "PartChoice",
    "WeightAverage",
    "reference_gold",
    "score_split",
    "selection_score",
]


SELECTION: dict[Selection, Callable[[dict[str, float]], float]] = {
    Selection.COMBINED: lambda m: m["target_mean"] + 5.0 * (1.0 - m["source_acc"]),
    Selection.SOURCE_ACC: lambda m: -m["source_acc"],
    Selection.TARGET_MEAN: lambda m: m["target_mean"],
    Selection.DEV_LOSS: lambda m: m["loss"],
}
"""`train.selection` -> the dev score of an epoch, lower is better. `combined` trades 1 point of
source accuracy for 0.05 block of target mean (the paper's run-to-run spread of each); `dev_loss`
is the training objective on dev (the Bisk et al. 2016 baselines' selection)."""


def selection_score(metrics: dict[str, float], selection: Selection | str) -> float:
    """The `selection` score of one epoch's dev metrics (lower is better)."""
    return SELECTION[Selection(selection)](metrics)


PART_SELECTION: dict[PartSelection, Callable[[ModelFamily], dict[str, nn.Module]]] = {
    PartSelection.JOINT: lambda model: {},
    PartSelection.SEPARATE: lambda model: model.parts(),
}
"""`train.part_selection` -> the parts of a model whose epochs are chosen each on its own (none:
one epoch for the whole model)."""

PART_SCORES: dict[str, Callable[[dict[str, float], Selection], float]] = {
    "source": lambda m, sel: m["loss_source"] if sel == Selection.DEV_LOSS else -m["source_acc"],
    "target": lambda m, sel: m["loss_target"] if sel == Selection.DEV_LOSS else m["target_mean"],
}
"""A part -> its own dev score (lower is better) under `train.selection`: a part's own term of
the dev loss for `dev_loss` (the Bisk baselines, whose towers the original selected as separate
runs), else its own metric (the source model by source accuracy, the target model by target
mean: the two rows "Non-Joint Training for Source / for Target" of Table 1)."""


class PartChoice:
    """The best epoch of each part of a two-model family, and the weights made of each part's
    best epoch (`train.part_selection: separate`; ours). A part's tensors are the
    state-dict entries under its attribute name (`source_model.`, `target_tower.`, ...); the
    parts hold every tensor of the model."""

    def __init__(self, model: ModelFamily, parts: dict[str, nn.Module]) -> None:
        names = {id(module): name for name, module in cast(nn.Module, model).named_children()}
        self.prefixes = {part: f"{names[id(module)]}." for part, module in parts.items()}
        keys = list(model.state_dict())
        loose = [k for k in keys if not any(k.startswith(p) for p in self.prefixes.values())]
        if loose:
            raise ValueError(f"tensors outside every part: {', '.join(loose[:5])}")
        self.scores: dict[str, float] = {part: math.inf for part in parts}
        self.epochs: dict[str, int] = {part: -1 for part in parts}
        self.weights: dict[str, torch.Tensor] = {}

    def update(
        self, model: ModelFamily, epoch: int, dev: dict[str, float], selection: Selection
    ) -> list[str]:
        """Take the parts whose score improved at `epoch` from `model`; returns their names."""
        improved = []
        for part in self.prefixes:
            score = PART_SCORES[part](dev, selection)
            if score < self.scores[part]:
                self.scores[part], self.epochs[part] = score, epoch
                improved.append(part)
        if improved:
            current = model.state_dict()
            prefixes = tuple(self.prefixes[part] for part in improved)
            for key, value in current.items():
                if key.startswith(prefixes):
                    self.weights[key] = value.detach().clone()
        return improved

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The composed weights, each part's from its best epoch (what `save_weights` writes)."""
        return self.weights

    def resume_state(self) -> dict[str, Any]:
        return {"scores": dict(self.scores), "epochs": dict(self.epochs)}

    def restore(self, state: dict[str, Any], best_file: Path) -> None:
        """Resume: the scores and epochs from the resume state, the weights from `best.safetensors`."""
        self.scores = {part: float(state["scores"][part]) for part in self.prefixes}
        self.epochs = {part: int(state["epochs"][part]) for part in self.prefixes}
        if best_file.exists():
            self.weights = load_weights(best_file)[0]


class WeightAverage(torch.optim.swa_utils.AveragedModel):
    """The running mean of the model's end-of-epoch weights from epoch `train.average_from` on
    (stochastic weight averaging, Izmailov et al. 2018, with Adam's constant rate; beyond the
    paper). `module` is the averaged model, scored, selected and saved in the model's place.
    The models hold no batch statistics (layer norm only), so nothing needs recomputing."""

    def __init__(self, model: ModelFamily, average_from: int) -> None:
        super().__init__(cast(torch.nn.Module, model))
        self.average_from = average_from

    def add(self, model: ModelFamily) -> None:
        """Fold the model's current weights into the mean."""
        self.update_parameters(cast(torch.nn.Module, model))

    @property
    def averaged(self) -> ModelFamily:
        """The model holding the mean weights."""
        return cast(ModelFamily, self.module)

    def holds(self, epoch: int) -> bool:
        """Whether the weights scored after (0-based) `epoch` are the average."""
        return epoch + 1 >= self.average_from


@torch.inference_mode()
def score_split(
    model: ModelFamily,
    criterion: Criterion,
    batch: Batch,
    cfg: Config,
    stage: Stage,
    part_losses: bool = False,
    mirror_ids: torch.Tensor | None = None,
) -> dict[str, float]:
    """The paper's five metrics of one model on a whole split, and `loss`, the criterion's
    `total` there (eval mode, no noise: the training objective), from one pass of the model;
    with `part_losses` also `loss_source` and `loss_target`, its source and target terms. With
    `mirror_ids` and `model.mirror_average` other than `none`, the model reads each world
    both ways, as `predict` does (the loss is then the averaged reading's).

    The pass runs in the length-sorted chunks `predict` uses, so the metrics are exactly what
    `predict` and `evaluate` give for the model; `loss` is the chunks' totals weighted by their
    sizes. A sampling stage estimates L_N with its own generator (seeded by the run's seed), so
    scoring dev neither draws from the training random stream nor differs between epochs by
    chance.
    """
    model.eval()
    criterion.eval()
    generator = torch.Generator(device=batch.words.device).manual_seed(cfg.seed)
    chunks = length_sorted_chunks(batch.lengths)
    sources, targets, loss = [], [], 0.0
    parts = {"loss_source": 0.0, "loss_target": 0.0}
    for rows in chunks:
        sub = batch.index(rows)
        out = forward(model, sub, mirror_ids, cfg.model.mirror_average)
        gold = reference_gold(sub, cfg)
        losses = criterion(out, sub.source, sub.target / BLOCK_LENGTH, stage, generator, gold)
        loss += losses["total"].item() * len(rows)
        if part_losses:
            parts["loss_source"] += losses["source"].item() * len(rows)
            parts["loss_target"] += losses["target"].item() * len(rows)
        predicted = outputs_of(out, readout_of(cfg.loss))
        sources.append(predicted["source_probs"].argmax(-1))  # (C,)
        targets.append(predicted["target"])  # (C, 3) block lengths
    unsort = torch.argsort(torch.cat(chunks))
    metrics = compute_metrics(
        batch.world.cpu().numpy(),
        batch.source.cpu().numpy(),
        torch.cat(sources)[unsort].cpu().numpy(),
        batch.target.cpu().numpy(),
        torch.cat(targets)[unsort].cpu().numpy() * BLOCK_LENGTH,
    )
    extra = {k: v / len(batch) for k, v in parts.items()} if part_losses else {}
    return {**metrics, "loss": loss / len(batch), **extra}


def reference_gold(batch: Batch, cfg: Config) -> torch.Tensor | None:
    """The gold reference blocks (B, N) when the reference loss is on, else None."""
    if cfg.loss.reference_weight <= 0:
        return None
    return gold_references(batch.world, batch.target, batch.source, batch.block_mask)
