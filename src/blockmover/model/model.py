"""SourceTargetModel: encoders + attention + heads; NonJointModel: two of them.

Section "Models" (Figure 2). The model reads a padded batch (world in metres) and returns
named outputs in block lengths; losses (`losses.py`) and predictions (`predict.py`) read them.

Joint training (section "Joint Training") is one SourceTargetModel whose source and reference
roles share the word embedding, LSTM, block encoder and bilinear matrices. Non-joint training
(`model.joint: false`) is `NonJointModel`: two SourceTargetModels with no shared parameter; the
first supplies the source, the second the reference and offset, so the summed loss trains each
on its own objective. Each computes only the attention roles it supplies (`roles`): the rest
would reach no output and get no gradient, so skipping them saves their work and changes the
outputs and gradients only by float rounding (a test checks this; the smaller convolutions sum
in another order).

`model.registry.build_model` turns a ModelConfig into one of these or a baseline.
"""

from __future__ import annotations

import torch
from torch import nn

from blockmover.config import ModelConfig
from blockmover.constants import BLOCK_LENGTH
from blockmover.features import (
    COUNT_FEATURES,
    FEATURE_SETS,
    RELATIONAL_FEATURES,
    block_features,
    count_features,
    relational_features,
)
from blockmover.model.attention import ROLES, build_attention
from blockmover.model.encoders import BlockEncoder, InstructionEncoder, LabelEncoder
from blockmover.model.heads import OffsetHead, masked_logits
from blockmover.model.output import ModelOutput, xavier_init
from blockmover.model.relational import RelationEncoder


class SourceTargetModel(nn.Module):
    """The paper's model for one attention kind and feature set.

    Beyond the paper, each off by default (docs/best.md): `relational_features`
    appends seven features to f_{b_i}, `count_features` sixteen more; `relation_layers` > 0
    passes the block embeddings c_i through a RelationEncoder (blocks read the words and each
    other) before the bilinear scoring;
    `exclude_source` adds log(1 - P(S = b_i)) (no gradient into the source) to the reference
    logits, since a block is not placed against itself; `block_offset` gives each candidate
    reference its own offset o_i = W_2 sigmoid(W_1 s + V c_i + a_1) + a_2, so that mu_o = E[o_R]
    and t_E = E[R + o_R], instead of one offset from the sentence alone; `block_labels` lets a
    labeled block read its label's words and where the sentence spells them (`LabelEncoder`);
    `axis_references` lets each axis d of the target read its own reference, P(R^d = b_i) ∝
    exp(A_R(c_i, H) + w_d^T tanh(U [c_i; s] + a)), so that "in the column of X, a row above Y"
    takes x from X and z from Y (`AxisReferences`; t_E,d = E[R^d + o_{R^d},d]). Its last layer
    starts at zero: a new model starts as the one-reference model.
    """

    def __init__(self, cfg: ModelConfig, vocab_size: int):
        super().__init__()
        self.features = cfg.features
        self.board_half_extent = cfg.board_half_extent
        self.feature_scale = cfg.feature_scale
        self.encoder = InstructionEncoder(
            vocab_size, cfg.embedding_dim, cfg.hidden_dim, cfg.dropout
        )
        self.relational_features = cfg.relational_features
        self.count_features = cfg.count_features
        extra = RELATIONAL_FEATURES if cfg.relational_features else 0
        extra += COUNT_FEATURES if cfg.count_features else 0
        self.block_encoder = BlockEncoder(FEATURE_SETS[cfg.features] + extra, cfg.block_dim)
        self.relation: RelationEncoder | None = None
        if cfg.relation_layers > 0:
            self.relation = RelationEncoder(
                cfg.block_dim, cfg.hidden_dim, cfg.relation_layers, cfg.relation_heads, cfg.dropout
            )
        self.exclude_source = cfg.exclude_source
        self.attention = build_attention(cfg)
        self.sentence_dim = self.attention.sentence_dim
        self.offset = OffsetHead(self.sentence_dim, cfg.offset_hidden)
        self.block_offset: nn.Linear | None = None
        if cfg.block_offset:  # V in o_i = W_2 sigmoid(W_1 s + V c_i + a_1) + a_2
            self.block_offset = nn.Linear(cfg.block_dim, cfg.offset_hidden, bias=False)
        self.labels: LabelEncoder | None = None
        if cfg.block_labels:
            self.labels = LabelEncoder(cfg.embedding_dim, cfg.hidden_dim, cfg.block_dim)
        self.axis_references: AxisReferences | None = None
        if cfg.axis_references:
            self.axis_references = AxisReferences(
                cfg.block_dim, self.sentence_dim, cfg.offset_hidden
            )
        xavier_init(self)
        if self.axis_references is not None:
            self.axis_references.start_as_one()

    def forward(
        self,
        words: torch.Tensor,
        lengths: torch.Tensor,
        world: torch.Tensor,
        block_mask: torch.Tensor,
        labels: torch.Tensor | None = None,
        roles: tuple[str, ...] = ROLES,
        spelled: torch.Tensor | None = None,
    ) -> ModelOutput:
        """(B, L) ids, (B,) lengths, (B, N, 3) metres, (B, N) mask, optional (B, N, K) block label
        ids and (B, N, L) words that spell them (`Batch.spelled`) -> ModelOutput, with the
        outputs of the attention roles not in `roles` None. A model without `block_labels` reads
        every block as blank."""
        word_mask = words != 0  # (B, L)
        hidden, last = self.encoder(words, lengths)  # (B, L, D), (B, D)
        feats = block_features(world, block_mask, self.features, self.board_half_extent)
        feats = feats * self.feature_scale  # (B, N, F)
        if self.relational_features:
            feats = torch.cat([feats, relational_features(world, block_mask)], -1)  # (B, N, F + 7)
        if self.count_features:
            feats = torch.cat([feats, count_features(world, block_mask)], -1)  # (B, N, F' + 16)
        named = None
        if self.labels is not None and labels is not None:
            named = self.labels(labels, words, hidden, self.encoder.embedding, spelled)  # (B,N,C)
        blocks = self.block_encoder(feats, named)  # (B, N, C)
        if self.relation is not None:
            blocks = self.relation(blocks, block_mask, world, hidden, word_mask)  # (B, N, C)
        attended = self.attention(hidden, word_mask, last, blocks, roles)
        sentence = attended.sentence
        source_logits = _masked(attended.source_scores, block_mask)  # (B, N)
        reference_logits = _masked(attended.reference_scores, block_mask)  # (B, N)
        if self.exclude_source and source_logits is not None and reference_logits is not None:
            not_source = 1.0 - torch.softmax(source_logits, -1).detach()  # (B, N)
            reference_logits = reference_logits + torch.log(not_source.clamp(min=1e-4))
        axis_logits = None
        if self.axis_references is not None and reference_logits is not None:
            assert sentence is not None  # the reference role comes with the offset role
            axis_logits = reference_logits[:, :, None] + self.axis_references(blocks, sentence)
        return ModelOutput(
            source_logits=source_logits,  # (B, N)
            reference_logits=reference_logits,  # (B, N)
            offset_mean=self._offset(sentence, blocks, reference_logits, axis_logits),  # (B, 3)
            block_positions=world / BLOCK_LENGTH,  # (B, N, 3) block lengths
            offset_sentence=sentence,
            source_word_weights=attended.source_word_weights,
            reference_word_weights=attended.reference_word_weights,
            axis_reference_logits=axis_logits,  # (B, N, 3) or None
        )

    def _offset(
        self,
        sentence: torch.Tensor | None,
        blocks: torch.Tensor,
        reference_logits: torch.Tensor | None,
        axis_logits: torch.Tensor | None = None,
    ) -> torch.Tensor | None:
        """mu_o (B, 3): from the sentence alone (the paper), or E[o_R] (`block_offset`), each
        axis under its own reference with `axis_references`."""
        if sentence is None:
            return None
        if self.block_offset is None or reference_logits is None:
            return self.offset(sentence)  # (B, 3)
        inner = self.offset.hidden(sentence)[:, None, :] + self.block_offset(blocks)  # (B, N, H)
        per_block = self.offset.out(torch.sigmoid(inner))  # (B, N, 3): o_i
        if axis_logits is not None:
            axis_weights = torch.softmax(axis_logits, 1)  # (B, N, 3): P(R^d = b_i)
            return torch.einsum("bnd,bnd->bd", axis_weights, per_block)  # (B, 3)
        weights = torch.softmax(reference_logits, -1)  # (B, N): P(R = b_i)
        return torch.einsum("bn,bnd->bd", weights, per_block)  # (B, 3)

    def clip_groups(self) -> list[list[nn.Parameter]]:
        """One group, the LSTM's parameters: the paper clips gradients there."""
        return [list(self.encoder.lstm.parameters())]

    def parts(self) -> dict[str, nn.Module]:
        """One model trained as a whole has no parts to choose separately."""
        return {}


class NonJointModel(nn.Module):
    """Section "Joint Training", its ablation: separate source and target models."""

    def __init__(self, cfg: ModelConfig, vocab_size: int):
        super().__init__()
        self.source_model = SourceTargetModel(cfg, vocab_size)
        self.target_model = SourceTargetModel(cfg, vocab_size)
        self.sentence_dim = self.target_model.sentence_dim

    def forward(
        self,
        words: torch.Tensor,
        lengths: torch.Tensor,
        world: torch.Tensor,
        block_mask: torch.Tensor,
        labels: torch.Tensor | None = None,
        spelled: torch.Tensor | None = None,
    ) -> ModelOutput:
        source = self.source_model(words, lengths, world, block_mask, labels, ("source",), spelled)
        target = self.target_model(
            words, lengths, world, block_mask, labels, ("reference", "offset"), spelled
        )
        return ModelOutput(
            source_logits=source.source_logits,
            reference_logits=target.reference_logits,
            offset_mean=target.offset_mean,
            block_positions=target.block_positions,
            offset_sentence=target.offset_sentence,
            source_word_weights=source.source_word_weights,
            reference_word_weights=target.reference_word_weights,
            axis_reference_logits=target.axis_reference_logits,
        )

    def clip_groups(self) -> list[list[nn.Parameter]]:
        """Each model's LSTM, a group each (`train.clip_scope` decides whether one norm spans
        them, the default, or each model clips its own, as two separate runs would)."""
        return self.source_model.clip_groups() + self.target_model.clip_groups()

    def parts(self) -> dict[str, nn.Module]:
        """The two models, for choosing each one's epoch by its own task
        (`train.part_selection: separate`): the paper reports them as two rows of Table 1."""
        return {"source": self.source_model, "target": self.target_model}


class AxisReferences(nn.Module):
    """How each axis d's reference logit departs from the one reference's (B, N, 3):
    w_d^T tanh(U [c_i; s] + a), from a block's vector c_i (which has read the words) and the
    offset role's sentence vector s. Beyond the paper, whose R is one block for the whole
    target; labeled sentences often place a block by two ("below 8 and in line with 6")."""

    def __init__(self, block_dim: int, sentence_dim: int, hidden: int):
        super().__init__()
        self.hidden = nn.Linear(block_dim + sentence_dim, hidden)  # U, a
        self.out = nn.Linear(hidden, 3, bias=False)  # w_x, w_y, w_z

    def start_as_one(self) -> None:
        """Zero the last layer: every axis starts on the one reference distribution."""
        nn.init.zeros_(self.out.weight)

    def forward(self, blocks: torch.Tensor, sentence: torch.Tensor) -> torch.Tensor:
        """(B, N, C) blocks, (B, D_s) sentence -> (B, N, 3) logit departures."""
        both = torch.cat([blocks, sentence[:, None, :].expand(-1, blocks.shape[1], -1)], -1)
        return self.out(torch.tanh(self.hidden(both)))  # (B, N, 3)


def _masked(scores: torch.Tensor | None, block_mask: torch.Tensor) -> torch.Tensor | None:
    return None if scores is None else masked_logits(scores, block_mask)
