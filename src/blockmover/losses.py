"""Losses (sections "Source Block Selection" and "Inference: Sampling vs Expectation").

- L_src = -log P(S = gold | I) (`loss.source: nll`), or, for the Bisk et al. (2016) baselines,
  the squared error between a regressed source position and the gold source block's
  (`loss.source: position`).
- L_exp = ||t_gt - (E[R] + E[O])||^2, in block lengths.
- L_N (annealing) and L_smp = L_1: sample N (reference, offset) pairs, predict their average,
  and take the Euclidean distance to t_gt. It is minimised by REINFORCE over K groups of N pairs
  with a linear-regression baseline b = w^T s + c on the (detached) offset sentence vector s,
  itself fitted by least squares (Williams 1992; Ranzato et al. 2016).
- The annealing schedule (section "Training Details"): expectation loss, then N = 20, 15, 10, 8,
  6, 5, 4, 3, 2, 1.

Choices (README "Deviations and choices"): L_N uses the Euclidean norm (its N -> infinity limit is
||t_gt - t_E||, the paper's "expectation loss with L1 norm"); the schedule's stage lengths, K and
sigma are config values chosen on dev.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from blockmover.config import LossConfig
from blockmover.model.model import ModelOutput


@dataclass(frozen=True)
class Stage:
    """What the target loss is in one epoch: `samples` = 0 means the expectation loss."""

    samples: int

    @property
    def name(self) -> str:
        return "expectation" if self.samples == 0 else f"sampling-N{self.samples}"


def annealing_schedule(cfg: LossConfig, epochs: int) -> list[Stage]:
    """The target loss of every epoch."""
    if cfg.target == "expectation":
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
    return F.cross_entropy(output.source_logits, source)


def source_position_loss(output: ModelOutput, source: torch.Tensor) -> torch.Tensor:
    """Squared distance between the predicted source position (B, 3) and the gold source block,
    in block lengths, mean over the batch (Bisk et al. 2016's end-to-end models regress positions)."""
    if output.source_position is None:
        raise ValueError("loss.source: position needs a model that predicts a source position")
    rows = torch.arange(len(source), device=source.device)
    gold = output.block_positions[rows, source]  # (B, 3)
    return ((gold - output.source_position) ** 2).sum(-1).mean()


SOURCE_LOSSES: dict[str, Callable[[ModelOutput, torch.Tensor], torch.Tensor]] = {
    "nll": source_loss,
    "position": source_position_loss,
}


def build_source_loss(name: str) -> Callable[[ModelOutput, torch.Tensor], torch.Tensor]:
    """The source loss `loss.source` names: (output, gold source (B,)) -> scalar."""
    if name not in SOURCE_LOSSES:
        raise ValueError(f"loss.source must be one of {', '.join(SOURCE_LOSSES)}, not '{name}'")
    return SOURCE_LOSSES[name]


def expectation_loss(output: ModelOutput, target: torch.Tensor) -> torch.Tensor:
    """Squared distance between t_gt (B, 3) and t_E, in block lengths, mean over the batch."""
    return ((target - output.expected_target) ** 2).sum(-1).mean()


def sample_targets(
    output: ModelOutput, groups: int, samples: int, offset_std: float, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Draw K groups of N (r, o) pairs; return group means (B, K, 3) and log-probs (B, K)."""
    probs = output.reference_probs.detach()  # (B, N_blocks)
    batch = probs.shape[0]
    draws = torch.multinomial(probs, groups * samples, replacement=True, generator=generator)
    draws = draws.view(batch, groups, samples)  # (B, K, N)
    positions = output.block_positions[torch.arange(batch)[:, None, None], draws]  # (B, K, N, 3)
    mean = output.offset_mean[:, None, None, :]  # (B, 1, 1, 3)
    noise = torch.randn(positions.shape, generator=generator, device=positions.device)
    offsets = mean.detach() + offset_std * noise  # (B, K, N, 3)
    log_reference = (
        torch.log_softmax(output.reference_logits, -1)
        .gather(1, draws.view(batch, -1))
        .view(batch, groups, samples)
    )  # (B, K, N)
    log_offset = -0.5 * ((offsets - mean) ** 2).sum(-1) / offset_std**2  # (B, K, N)
    predicted = (positions + offsets).mean(dim=2)  # (B, K, 3)
    return predicted, (log_reference + log_offset).sum(-1)  # (B, K, 3), (B, K)


class TargetCriterion(nn.Module):
    """The target loss of one stage; holds the REINFORCE baseline's parameters."""

    def __init__(self, cfg: LossConfig, sentence_dim: int):
        super().__init__()
        self.cfg = cfg
        self.baseline = nn.Linear(sentence_dim, 1)
        nn.init.zeros_(self.baseline.weight)
        nn.init.zeros_(self.baseline.bias)

    def forward(
        self,
        output: ModelOutput,
        target: torch.Tensor,
        stage: Stage,
        generator: torch.Generator,
    ) -> dict[str, torch.Tensor]:
        """Named losses; `target_loss` is what is optimised, `target_distance` what is reported,
        `target_objective` the value of the objective (L_exp, or L_N estimated by the samples)."""
        if stage.samples == 0:
            loss = expectation_loss(output, target)
            return {
                "target_loss": loss,
                "target_distance": loss.detach().sqrt(),
                "target_objective": loss.detach(),
            }
        predicted, log_prob = sample_targets(
            output, self.cfg.samples, stage.samples, self.cfg.offset_std, generator
        )
        distance = torch.linalg.vector_norm(target[:, None, :] - predicted, dim=-1)  # (B, K)
        baseline = self.baseline(output.offset_sentence.detach())  # (B, 1)
        advantage = (distance - baseline).detach()  # (B, K)
        reinforce = (advantage * log_prob).mean()
        baseline_loss = ((baseline - distance.detach()) ** 2).mean()
        return {
            "target_loss": reinforce + baseline_loss,
            "target_distance": distance.mean().detach(),
            "target_objective": distance.mean().detach(),
            "baseline_loss": baseline_loss.detach(),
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
