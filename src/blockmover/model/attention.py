"""The three bilinear attention modules (section "Bilinear Attention Modules").

One contract for all of them: `forward(hidden, word_mask, last, blocks)` -> AttentionOutput with
the source scores A_S(c_i, H) and reference scores A_R(c_i, H), both (B, N), and the sentence
vector the offset MLP reads (B, D_s). Three *roles* ("source", "reference", "offset") each have
their own context parameters, while the block-instruction bilinear matrices are shared by the
source and reference roles (section "Reference and Offset Distributions": "a separate attention
module A_R with independent context parameters but shared block-instruction bilinear matrices").
The roles' context parameters are stored side by side in one layer so that one matrix product
serves all three.

What "own context parameters" is for each module (README "Deviations and choices"):
- cnn: each role has its own convolution filters; h_CNN^role is scored by the shared W_A and
  h_CNN^offset feeds the offset MLP (the paper's mu_o = W_2 sigma(W_1 h_CNN + a_1) + a_2).
- last-hidden: each role has its own tanh(W_role h_m + b_role); the paper's bare c_i^T W_A h_m
  would otherwise give P(R) = P(S).
- dual: each role has its own tanh projection u_t = tanh(W_role h_t + b_role) of every hidden
  state; W_word and W_block are shared. The offset reads its role's projection of h_m.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

ROLES = ("source", "reference", "offset")


@dataclass
class AttentionOutput:
    source_scores: torch.Tensor  # (B, N), before masking
    reference_scores: torch.Tensor  # (B, N)
    sentence: torch.Tensor  # (B, D_s): the offset role's sentence vector
    source_word_weights: torch.Tensor | None = None  # (B, N, L): a_{i,t}, dual attention only
    reference_word_weights: torch.Tensor | None = None


def bilinear(blocks: torch.Tensor, matrix: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
    """c_i^T W s for a sentence vector s (B, D) or one vector per block s (B, N, D) -> (B, N)."""
    projected = blocks @ matrix  # (B, N, D)
    if context.dim() == 2:
        return torch.einsum("bnd,bd->bn", projected, context)
    return (projected * context).sum(-1)


def _matrix(rows: int, cols: int) -> nn.Parameter:
    return nn.Parameter(nn.init.xavier_uniform_(torch.empty(rows, cols)))


class CnnAttention(nn.Module):
    """A(c_i, H) = c_i^T W_A h_CNN, with h_CNN = max-pooled ReLU convolutions over H (Kim 2014)."""

    def __init__(self, hidden_dim: int, block_dim: int, kernel_sizes: list[int], filters: int):
        super().__init__()
        # One convolution per kernel size, with the three roles' filters as its output channels.
        self.convs = nn.ModuleList(
            nn.Conv1d(hidden_dim, len(ROLES) * filters, k, padding=k // 2) for k in kernel_sizes
        )
        self.filters = filters
        self.sentence_dim = len(kernel_sizes) * filters
        self.attention_matrix = _matrix(block_dim, self.sentence_dim)  # W_A, shared

    def contexts(self, hidden: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        """(B, L, D) -> (B, roles, K * F): h_CNN for every role."""
        batch, length, _ = hidden.shape
        channels = hidden.transpose(1, 2)  # (B, D, L)
        pooled = []
        for conv in self.convs:
            maps = torch.relu(conv(channels))[..., :length]  # (B, roles * F, L)
            maps = maps.masked_fill(~word_mask[:, None, :], 0.0)  # ReLU >= 0: padding never wins
            pooled.append(maps.amax(dim=-1).view(batch, len(ROLES), self.filters))
        return torch.cat(pooled, dim=-1)  # (B, roles, K * F)

    def forward(self, hidden, word_mask, last, blocks) -> AttentionOutput:
        context = self.contexts(hidden, word_mask)  # (B, roles, K * F)
        return AttentionOutput(
            source_scores=bilinear(blocks, self.attention_matrix, context[:, 0]),
            reference_scores=bilinear(blocks, self.attention_matrix, context[:, 1]),
            sentence=context[:, 2],
        )


class LastHiddenAttention(nn.Module):
    """A(c_i, H) = c_i^T W_A tanh(W_role h_m + b_role)."""

    def __init__(self, hidden_dim: int, block_dim: int):
        super().__init__()
        self.context = nn.Linear(hidden_dim, len(ROLES) * hidden_dim)  # the roles side by side
        self.sentence_dim = hidden_dim
        self.attention_matrix = _matrix(block_dim, hidden_dim)  # W_A, shared

    def forward(self, hidden, word_mask, last, blocks) -> AttentionOutput:
        context = torch.tanh(self.context(last)).view(len(last), len(ROLES), -1)  # (B, roles, D)
        return AttentionOutput(
            source_scores=bilinear(blocks, self.attention_matrix, context[:, 0]),
            reference_scores=bilinear(blocks, self.attention_matrix, context[:, 1]),
            sentence=context[:, 2],
        )


class DualAttention(nn.Module):
    """Word-to-block then block-to-instruction attention (the equations for a_{i,t} and z_i).

    score(c_i, u_t) = c_i^T W_word u_t;  a_{i,t} = softmax over t;  z_i = sum_t a_{i,t} u_t;
    A(c_i, H) = c_i^T W_block z_i.
    """

    def __init__(self, hidden_dim: int, block_dim: int):
        super().__init__()
        self.context = nn.Linear(hidden_dim, len(ROLES) * hidden_dim)  # the roles side by side
        self.sentence_dim = hidden_dim
        self.word_matrix = _matrix(block_dim, hidden_dim)  # W_word, shared
        self.block_matrix = _matrix(block_dim, hidden_dim)  # W_block, shared

    def _role(self, blocks, words, word_mask) -> tuple[torch.Tensor, torch.Tensor]:
        word_scores = (blocks @ self.word_matrix) @ words.transpose(1, 2)  # (B, N, L)
        word_scores = word_scores.masked_fill(~word_mask[:, None, :], float("-inf"))
        word_weights = torch.softmax(word_scores, dim=-1)  # (B, N, L): a_{i,t}
        per_block = word_weights @ words  # (B, N, D): z_i
        return bilinear(blocks, self.block_matrix, per_block), word_weights

    def forward(self, hidden, word_mask, last, blocks) -> AttentionOutput:
        batch, length, dim = hidden.shape
        words = torch.tanh(self.context(hidden)).view(
            batch, length, len(ROLES), dim
        )  # (B, L, roles, D)
        source, source_weights = self._role(blocks, words[:, :, 0], word_mask)
        reference, reference_weights = self._role(blocks, words[:, :, 1], word_mask)
        offset_weight = self.context.weight[2 * dim :]  # the offset role's rows
        offset_bias = self.context.bias[2 * dim :]
        sentence = torch.tanh(last @ offset_weight.T + offset_bias)  # (B, D)
        return AttentionOutput(source, reference, sentence, source_weights, reference_weights)


ATTENTION = {"cnn": CnnAttention, "last-hidden": LastHiddenAttention, "dual": DualAttention}


def build_attention(
    name: str, hidden_dim: int, block_dim: int, kernel_sizes: list[int], filters: int
) -> nn.Module:
    """The registry's only reader of configuration."""
    if name not in ATTENTION:
        raise ValueError(f"unknown attention '{name}': use one of {', '.join(ATTENTION)}")
    if name == "cnn":
        return CnnAttention(hidden_dim, block_dim, list(kernel_sizes), filters)
    return ATTENTION[name](hidden_dim, block_dim)
