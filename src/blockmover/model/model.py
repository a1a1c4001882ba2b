"""SourceTargetModel: encoders + attention + heads, and `build_model(cfg, vocab_size)`.

Section "Models" (Figure 2). The model reads a padded batch (world in metres) and returns
named outputs in block lengths; losses (`losses.py`) and predictions (`predict.py`) read them.

Joint training (section "Joint Training") is one SourceTargetModel whose source and reference
roles share the word embedding, LSTM, block encoder and bilinear matrices. Non-joint training
(`model.joint: false`) is `NonJointModel`: two SourceTargetModels with no shared parameter; the
first supplies the source, the second the reference and offset, so the summed loss trains each
on its own objective. Each computes only the attention roles it supplies (`roles`): the rest
would reach no output and get no gradient, so skipping them changes the outputs and gradients
only by float rounding (a test checks this; the smaller convolutions sum in another order) and
makes a non-joint epoch about a fifth faster alone, more with two runs sharing the machine (466 s
-> 266 s a run in the README's 8-seed `reproduce`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from blockmover.config import ModelConfig
from blockmover.features import BLOCK_LENGTH, FEATURE_SETS, block_features
from blockmover.model.attention import ROLES, build_attention
from blockmover.model.encoders import BlockEncoder, InstructionEncoder
from blockmover.model.heads import OffsetHead, masked_logits


@dataclass
class ModelOutput:
    """Named outputs. Positions and offsets are in block lengths. A SourceTargetModel asked for
    a subset of the roles leaves the others' outputs None; every model's own output is whole."""

    source_logits: torch.Tensor  # (B, N), padded blocks at -1e9
    reference_logits: torch.Tensor  # (B, N)
    offset_mean: torch.Tensor  # (B, 3): mu_o
    block_positions: torch.Tensor  # (B, N, 3): the blocks, the values R takes
    offset_sentence: (
        torch.Tensor
    )  # (B, D_s): what the offset MLP read (the REINFORCE baseline's input)
    source_word_weights: torch.Tensor | None = None  # (B, N, L), dual attention only
    reference_word_weights: torch.Tensor | None = None
    source_position: torch.Tensor | None = None  # (B, 3): a regressed source position (baselines)

    @property
    def source_probs(self) -> torch.Tensor:
        return torch.softmax(self.source_logits, dim=-1)  # (B, N)

    @property
    def reference_probs(self) -> torch.Tensor:
        return torch.softmax(self.reference_logits, dim=-1)  # (B, N)

    @property
    def expected_reference(self) -> torch.Tensor:
        """E[R] = sum_i P(R = b_i) b_i: (B, 3)."""
        return torch.einsum("bn,bnd->bd", self.reference_probs, self.block_positions)

    @property
    def expected_target(self) -> torch.Tensor:
        """t_E = E[R] + E[O]: (B, 3)."""
        return self.expected_reference + self.offset_mean


class SourceTargetModel(nn.Module):
    """The paper's model for one attention kind and feature set."""

    def __init__(self, cfg: ModelConfig, vocab_size: int):
        super().__init__()
        self.features = cfg.features
        self.board_half_extent = cfg.board_half_extent
        self.feature_scale = cfg.feature_scale
        self.encoder = InstructionEncoder(
            vocab_size, cfg.embedding_dim, cfg.hidden_dim, cfg.dropout
        )
        self.block_encoder = BlockEncoder(FEATURE_SETS[cfg.features], cfg.block_dim)
        self.attention = build_attention(
            cfg.attention, cfg.hidden_dim, cfg.block_dim, cfg.cnn_kernel_sizes, cfg.cnn_filters
        )
        self.sentence_dim = self.attention.sentence_dim
        self.offset = OffsetHead(self.sentence_dim, cfg.offset_hidden)
        xavier_init(self)

    def forward(
        self,
        words: torch.Tensor,
        lengths: torch.Tensor,
        world: torch.Tensor,
        block_mask: torch.Tensor,
        roles: tuple[str, ...] = ROLES,
    ) -> ModelOutput:
        """(B, L) ids, (B,) lengths, (B, N, 3) metres, (B, N) mask -> ModelOutput, with the
        outputs of the attention roles not in `roles` None."""
        word_mask = words != 0  # (B, L)
        hidden, last = self.encoder(words, lengths)  # (B, L, D), (B, D)
        feats = block_features(world, block_mask, self.features, self.board_half_extent)
        feats = feats * self.feature_scale  # (B, N, F)
        blocks = self.block_encoder(feats)  # (B, N, C)
        attended = self.attention(hidden, word_mask, last, blocks, roles)
        sentence = attended.sentence
        return ModelOutput(
            source_logits=_masked(attended.source_scores, block_mask),  # (B, N)
            reference_logits=_masked(attended.reference_scores, block_mask),  # (B, N)
            offset_mean=None if sentence is None else self.offset(sentence),  # (B, 3)
            block_positions=world / BLOCK_LENGTH,  # (B, N, 3) block lengths
            offset_sentence=sentence,
            source_word_weights=attended.source_word_weights,
            reference_word_weights=attended.reference_word_weights,
        )

    def clipped_parameters(self) -> list[nn.Parameter]:
        """The LSTM's parameters: the paper clips gradients there."""
        return list(self.encoder.lstm.parameters())


class NonJointModel(nn.Module):
    """Section "Joint Training", its ablation: separate source and target models."""

    def __init__(self, cfg: ModelConfig, vocab_size: int):
        super().__init__()
        self.source_model = SourceTargetModel(cfg, vocab_size)
        self.target_model = SourceTargetModel(cfg, vocab_size)
        self.sentence_dim = self.target_model.sentence_dim

    def forward(self, words, lengths, world, block_mask) -> ModelOutput:
        source = self.source_model(words, lengths, world, block_mask, ("source",))
        target = self.target_model(words, lengths, world, block_mask, ("reference", "offset"))
        return ModelOutput(
            source_logits=source.source_logits,
            reference_logits=target.reference_logits,
            offset_mean=target.offset_mean,
            block_positions=target.block_positions,
            offset_sentence=target.offset_sentence,
            source_word_weights=source.source_word_weights,
            reference_word_weights=target.reference_word_weights,
        )

    def clipped_parameters(self) -> list[nn.Parameter]:
        return self.source_model.clipped_parameters() + self.target_model.clipped_parameters()


def _masked(scores: torch.Tensor | None, block_mask: torch.Tensor) -> torch.Tensor | None:
    return None if scores is None else masked_logits(scores, block_mask)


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


MODELS = {True: SourceTargetModel, False: NonJointModel}


def build_model(cfg: ModelConfig, vocab_size: int) -> nn.Module:
    """The one place that turns a ModelConfig into a module."""
    if cfg.kind == "source-target":
        return MODELS[cfg.joint](cfg, vocab_size)
    from blockmover.baselines import build_baseline  # registered there, imported lazily

    return build_baseline(cfg, vocab_size)
