"""Load trained runs and predict: one run or an ensemble of several.

Section "Inference: Sampling vs Expectation". The expectation model predicts t_E = E[R] + mu_o;
the sampling model reports one interpretable reference, the most probable block r*, and predicts
r* + mu_o. The source is argmax P(S).

Ensembles (section "Final Test Results", 8-model ensembles): source probabilities and reference
probabilities are averaged over members; the target is the mean of the members' targets (chosen
on dev against the alternative of re-deriving it from the averaged distributions; README), or
their elementwise median (`combine="median"`); `blockmover reproduce` picks between the two on dev.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from blockmover.checkpoint import BEST, LAST, load_weights
from blockmover.config import Config, config_from_dict
from blockmover.data import Batch, Vocab
from blockmover.features import BLOCK_LENGTH
from blockmover.model import build_model
from blockmover.model.model import ModelOutput


class RunError(ValueError):
    """A run folder that cannot be used; the message says why and what to do."""


@dataclass
class TrainedModel:
    """One trained run: its config, vocabulary and model (in eval mode)."""

    run_dir: Path
    config: Config
    vocab: Vocab
    model: torch.nn.Module
    epoch: int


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
    state, meta = load_weights(path)
    cfg = config_from_dict(meta["config"])
    vocab = Vocab(meta["vocab"])
    model = build_model(cfg.model, len(vocab))
    model.load_state_dict(state)
    model.to(device).eval()
    return TrainedModel(run_dir, cfg, vocab, model, int(meta.get("epoch", -1)))


def predicted_target(output: ModelOutput, target_mode: str) -> torch.Tensor:
    """(B, 3) block lengths: t_E for expectation models, r* + mu_o for sampling models."""
    if target_mode == "sampling":
        chosen = output.reference_probs.argmax(-1)  # (B,)
        rows = torch.arange(len(chosen))
        return output.block_positions[rows, chosen] + output.offset_mean
    return output.expected_target


@dataclass
class Prediction:
    """Arrays for a batch; positions in metres."""

    source: np.ndarray  # (B,)
    source_probs: np.ndarray  # (B, N)
    reference: np.ndarray  # (B,)
    reference_probs: np.ndarray  # (B, N)
    offset: np.ndarray  # (B, 3)
    target: np.ndarray  # (B, 3)
    source_word_weights: np.ndarray | None = None  # (B, L) for the predicted source
    reference_word_weights: np.ndarray | None = None  # (B, L) for the predicted reference


def length_sorted_chunks(lengths: torch.Tensor, chunk: int = 128) -> list[torch.Tensor]:
    """Row indices in chunks of similar instruction length: each chunk is cut to its longest
    instruction, so little padding is run."""
    return list(torch.argsort(lengths, stable=True).split(chunk))


def outputs_of(out: ModelOutput, target_mode: str) -> dict[str, torch.Tensor]:
    """What a prediction reads of a model's output."""
    result = {
        "source_probs": out.source_probs,
        "reference_probs": out.reference_probs,
        "offset": out.offset_mean,
        "target": predicted_target(out, target_mode),
    }
    if out.source_word_weights is not None:
        result["source_word_weights"] = out.source_word_weights
        result["reference_word_weights"] = out.reference_word_weights
    return result


@torch.no_grad()
def run_model(member: TrainedModel, batch: Batch) -> dict[str, torch.Tensor]:
    """One member's outputs on a batch already on the right device."""
    out = member.model(batch.words, batch.lengths, batch.world, batch.block_mask)
    return outputs_of(out, member.config.loss.target)


def _per_block(weights: torch.Tensor, chosen: torch.Tensor) -> np.ndarray:
    return weights[torch.arange(len(chosen)), chosen].cpu().numpy()  # (B, L)


COMBINES = ("mean", "median")


def predict(
    members: list[TrainedModel], batch: Batch, chunk: int = 128, combine: str = "mean"
) -> Prediction:
    """Predictions of one model or the ensemble of several, over a whole batch.

    Probabilities and offsets are averaged over members; the target is the members' mean, or with
    `combine="median"` their elementwise median (the mean of the two middle values for an even
    number of members).
    """
    if not members:
        raise RunError("no run folder given")
    if combine not in COMBINES:
        raise ValueError(f"combine must be one of {', '.join(COMBINES)}, not '{combine}'")
    device = next(members[0].model.parameters()).device
    chunks = length_sorted_chunks(batch.lengths, chunk)
    parts = []
    for rows in chunks:
        sub = batch.index(rows).to(device)
        outs = [run_model(m, sub) for m in members]
        mean = {k: torch.stack([o[k] for o in outs]).mean(0) for k in outs[0] if "word" not in k}
        if combine == "median":
            mean["target"] = torch.stack([o["target"] for o in outs]).quantile(0.5, dim=0)
        source, reference = mean["source_probs"].argmax(-1), mean["reference_probs"].argmax(-1)
        words = {}
        if "source_word_weights" in outs[0]:
            words = {
                "source_word_weights": _per_block(outs[0]["source_word_weights"], source),
                "reference_word_weights": _per_block(outs[0]["reference_word_weights"], reference),
            }
        parts.append(
            Prediction(
                source=source.cpu().numpy(),
                source_probs=mean["source_probs"].cpu().numpy(),
                reference=reference.cpu().numpy(),
                reference_probs=mean["reference_probs"].cpu().numpy(),
                offset=mean["offset"].cpu().numpy() * BLOCK_LENGTH,
                target=mean["target"].cpu().numpy() * BLOCK_LENGTH,
                **words,
            )
        )
    unsort = torch.argsort(torch.cat(chunks)).numpy()
    length = batch.words.shape[1]

    def gather(field: str) -> np.ndarray | None:
        values = [getattr(p, field) for p in parts]
        if values[0] is None:
            return None
        if field.endswith("word_weights"):  # (B, L_chunk) -> (B, L)
            values = [np.pad(v, ((0, 0), (0, length - v.shape[1]))) for v in values]
        return np.concatenate(values)[unsort]

    return Prediction(**{f: gather(f) for f in Prediction.__dataclass_fields__})
