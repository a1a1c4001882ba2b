"""Losses (sections "Source Block Selection" and "Inference: Sampling vs Expectation").

- L_src = -log P(S = gold | I) (`loss.source: nll`), or, for the Bisk et al. (2016) baselines,
  the squared error between a regressed source position and the gold source block's
  (`loss.source: position`).
- L_exp = ||t_gt - (E[R] + E[O])||^2, in block lengths (or, beyond the paper, its square root:
  `loss.target_distance`).
- L_N (annealing) and L_smp = L_1: sample N (reference, offset) pairs, predict their average,
  and take the Euclidean distance to t_gt. It is minimised by REINFORCE over K groups of N pairs
  with a linear-regression baseline b = w^T s + c on the (detached) offset sentence vector s,
  itself fitted by least squares (Williams 1992; Ranzato et al. 2016).
- The annealing schedule (section "Training Details"): expectation loss, then N = 20, 15, 10, 8,
  6, 5, 4, 3, 2, 1.

Choices (docs/deviations.md): L_N uses the Euclidean norm (its N -> infinity limit is
||t_gt - t_E||, the paper's "expectation loss with L1 norm"); the schedule's stage lengths, K and
sigma are config values chosen on dev.

`Criterion` (DETR's SetCriterion + weight_dict) computes every named loss of one batch and their
weighted `total`; the trainer optimises `total` and the dev scorer reports it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from blockmover.config import LossConfig, SourceLoss, TargetDistance, TargetLoss
from blockmover.errors import ConfigError
from blockmover.model.output import ModelOutput


@dataclass(frozen=True)
class Stage:
    """What the target loss is in one epoch: `samples` = 0 means the expectation loss."""

    samples: int

    @property
    def name(self) -> str:
        return "expectation" if self.samples == 0 else f"sampling-N{self.samples}"


def annealing_schedule(cfg: LossConfig, epochs: int) -> list[Stage]:
    """The target loss of every epoch."""
    if cfg.target == TargetLoss.EXPECTATION:
        return [Stage(0)] * epochs
    if not cfg.anneal:
        return [Stage(1)] * epochs
    stages = [Stage(0)] * cfg.anneal_expectation_epochs
    for n in cfg.anneal_samples:
        stages += [Stage(n)] * cfg.anneal_stage_epochs
    stages += [Stage(cfg.anneal_samples[-1])] * max(0, epochs - len(stages))
    return stages[:epochs]


def source_loss(output: ModelOutput, source: torch.Tensor) -> torch.Tensor:
    """Cross-entropy against the one-hot gold source, mean over the batch."""
    return F.cross_entropy(output.need("source_logits"), source)


def source_position_loss(output: ModelOutput, source: torch.Tensor) -> torch.Tensor:
    """Squared distance between the predicted source position (B, 3) and the gold source block,
    in block lengths, mean over the batch (Bisk et al. 2016's end-to-end models regress positions)."""
    if output.source_position is None:
        raise ConfigError(
            "loss.source: position needs a model that regresses a source position "
            "(model.kind bisk-ffn or bisk-rnn); use loss.source: nll"
        )
    rows = torch.arange(len(source), device=source.device)
    gold = output.block_positions[rows, source]  # (B, 3)
    return ((gold - output.source_position) ** 2).sum(-1).mean()


SOURCE_LOSSES: dict[SourceLoss, Callable[[ModelOutput, torch.Tensor], torch.Tensor]] = {
    SourceLoss.NLL: source_loss,
    SourceLoss.POSITION: source_position_loss,
}
"""`loss.source` -> (output, gold source (B,)) -> scalar."""


def build_source_loss(
    name: SourceLoss | str,
) -> Callable[[ModelOutput, torch.Tensor], torch.Tensor]:
    """The source loss `loss.source` names."""
    if name not in SOURCE_LOSSES:
        names = ", ".join(SOURCE_LOSSES)
        raise ValueError(f"loss.source cannot be {name!r}: use one of {names}")
    return SOURCE_LOSSES[SourceLoss(name)]


EUCLIDEAN_EPS = 1e-6  # block lengths squared: keeps the distance's gradient finite at 0

TARGET_DISTANCES: dict[TargetDistance, Callable[[torch.Tensor], torch.Tensor]] = {
    TargetDistance.SQUARED: lambda squared: squared,
    TargetDistance.EUCLIDEAN: lambda squared: torch.sqrt(squared + EUCLIDEAN_EPS),
}
"""`loss.target_distance` -> the expectation loss of one instruction from its squared error."""


def expectation_loss(
    output: ModelOutput,
    target: torch.Tensor,
    distance: TargetDistance = TargetDistance.SQUARED,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """The distance between t_gt (B, 3) and t_E in block lengths, mean over the batch: squared,
    the paper's L_exp, or (`loss.target_distance: euclidean`, beyond the paper) the distance
    itself, which the target mean reports and whose minimiser under doubt is a median rather
    than a mean (a prediction that commits to the likelier reading instead of splitting two).
    `weight` (B,), beyond the paper, scales each instruction's term before the mean."""
    squared = ((target - output.expected_target) ** 2).sum(-1)  # (B,)
    per_instruction = TARGET_DISTANCES[TargetDistance(distance)](squared)  # (B,)
    return (per_instruction if weight is None else per_instruction * weight).mean()


def sample_targets(
    output: ModelOutput, groups: int, samples: int, offset_std: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Draw K groups of N (r, o) pairs; return group means (B, K, 3) and log-probs (B, K)."""
    probs = output.reference_probs.detach()  # (B, N_blocks)
    batch = probs.shape[0]
    draws = torch.multinomial(probs, groups * samples, replacement=True, generator=generator)
    draws = draws.view(batch, groups, samples)  # (B, K, N)
    positions = output.block_positions[torch.arange(batch)[:, None, None], draws]  # (B, K, N, 3)
    mean = output.need("offset_mean")[:, None, None, :]  # (B, 1, 1, 3)
    noise = torch.randn(positions.shape, generator=generator, device=positions.device)
    offsets = mean.detach() + offset_std * noise  # (B, K, N, 3)
    log_reference = (
        torch.log_softmax(output.need("reference_logits"), -1)
        .gather(1, draws.view(batch, -1))
        .view(batch, groups, samples)
    )  # (B, K, N)
    log_offset = -0.5 * ((offsets - mean) ** 2).sum(-1) / offset_std**2  # (B, K, N)
    predicted = (positions + offsets).mean(dim=2)  # (B, K, 3)
    return predicted, (log_reference + log_offset).sum(-1)  # (B, K, 3), (B, K)


LOSS_NAMES = ("source", "target", "baseline")


def reference_loss(
    output: ModelOutput, gold: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """Beyond the paper: -log P(R in gold), the reference distribution told which blocks the
    target touches, mean over the instructions that have a gold reference (zero if none has).
    The paper leaves R latent; here it is weakly supervised (`loss.reference_weight`).
    `weight` (B,) scales each instruction's term before the mean."""
    logits = output.need("reference_logits")  # (B, N)
    has = gold.any(-1)  # (B,)
    if not bool(has.any()):
        return logits.sum() * 0.0
    log_probs = torch.log_softmax(logits, -1)  # (B, N)
    log_gold = torch.logsumexp(log_probs.masked_fill(~gold, float("-inf")), -1)  # (B,)
    if weight is not None:
        log_gold = log_gold * weight  # (B,)
    return -log_gold[has].mean()


class Criterion(nn.Module):
    """Every loss of one batch, by name, and their weighted total (DETR's SetCriterion).

    `forward(output, source, target, stage, generator)` -> {"source", "target", "baseline",
    "total", "target_distance"}: L_src (`loss.source`); the target loss of `stage` (L_exp, or
    REINFORCE's surrogate whose gradient estimates grad L_N); the squared error of the
    REINFORCE baseline b = w^T s + c (0 under the expectation loss); total = the weighted sum
    with `weights` (source: `loss.source_weight`, target and baseline: 1); `target_distance` is
    what the training log reports, not a loss (under the squared expectation loss the root of
    its mean, otherwise the mean distance).

    In eval mode (dev scoring) "target" is the value of the objective instead of the surrogate:
    L_exp itself, or L_N estimated by the samples, and "baseline" is 0, so "total" is the
    training objective source_weight * L_src + L_tgt on that split.

    The criterion holds the baseline's parameters; the optimizer trains them with the model's.
    """

    def __init__(self, cfg: LossConfig, sentence_dim: int):
        super().__init__()
        self.cfg = cfg
        self.source_loss = build_source_loss(cfg.source)
        self.weights = {
            "source": cfg.source_weight,
            "target": 1.0,
            "baseline": 1.0,
            "reference": cfg.reference_weight,
        }
        self.baseline = nn.Linear(sentence_dim, 1)
        nn.init.zeros_(self.baseline.weight)
        nn.init.zeros_(self.baseline.bias)

    def forward(
        self,
        output: ModelOutput,
        source: torch.Tensor,
        target: torch.Tensor,
        stage: Stage,
        generator: torch.Generator,
        gold_reference: torch.Tensor | None = None,
        target_weight: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """`source` (B,) gold block indices, `target` (B, 3) gold positions in block lengths,
        `gold_reference` (B, N) the gold reference blocks (`features.gold_references`), read only
        when `loss.reference_weight` > 0. `target_weight` (B,), beyond the paper, scales each
        instruction's target terms (the expectation loss and the reference loss) before their
        means (`train.synthetic_target_weight`); None, the paper's unweighted means. The logged
        `target_distance` stays the unweighted mean."""
        losses = {
            "source": self.source_loss(output, source),
            **self._target(output, target, stage, generator, target_weight),
        }
        w = self.weights
        # A fixed association, source + (target + baseline): a float sum depends on it, and the
        # losses logged in existing run folders were summed this way.
        total = w["source"] * losses["source"] + (
            w["target"] * losses["target"] + w["baseline"] * losses["baseline"]
        )
        if w["reference"] > 0:  # beyond the paper; absent, the paper's sum is untouched
            if gold_reference is None:
                raise ValueError("loss.reference_weight > 0 needs the gold reference blocks")
            losses["reference"] = reference_loss(output, gold_reference, target_weight)
            total = total + w["reference"] * losses["reference"]
        return {**losses, "total": total}

    def _target(
        self,
        output: ModelOutput,
        target: torch.Tensor,
        stage: Stage,
        generator: torch.Generator,
        weight: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """The "target", "baseline" and "target_distance" entries of one stage."""
        zero = target.new_zeros(())
        if stage.samples == 0:
            loss = expectation_loss(output, target, self.cfg.target_distance, weight)
            logged = loss.detach()
            if weight is not None:  # the logged distance stays the unweighted one
                logged = expectation_loss(output, target, self.cfg.target_distance).detach()
            squared = self.cfg.target_distance == TargetDistance.SQUARED
            return {
                "target": loss if self.training else loss.detach(),
                "baseline": zero,
                "target_distance": logged.sqrt() if squared else logged,
            }
        predicted, log_prob = sample_targets(
            output, self.cfg.samples, stage.samples, self.cfg.offset_std, generator
        )
        distance = torch.linalg.vector_norm(target[:, None, :] - predicted, dim=-1)  # (B, K)
        if not self.training:
            objective = distance.mean().detach()
            return {"target": objective, "baseline": zero, "target_distance": objective}
        baseline = self.baseline(output.need("offset_sentence").detach())  # (B, 1)
        advantage = (distance - baseline).detach()  # (B, K)
        if weight is not None:
            advantage = advantage * weight[:, None]  # (B, K)
        return {
            "target": (advantage * log_prob).mean(),
            "baseline": ((baseline - distance.detach()) ** 2).mean(),
            "target_distance": distance.mean().detach(),
        }


def reinforce_gradient_estimate(
    output: ModelOutput,
    target: torch.Tensor,
    groups: int,
    samples: int,
    offset_std: float,
    generator: torch.Generator,
) -> torch.Tensor:
    """The plain REINFORCE surrogate (no baseline) whose gradient estimates grad E[L_N]; for tests."""
    predicted, log_prob = sample_targets(output, groups, samples, offset_std, generator)
    distance = torch.linalg.vector_norm(target[:, None, :] - predicted, dim=-1)  # (B, K)
    return (distance.detach() * log_prob).mean()
