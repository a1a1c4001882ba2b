"""The three bilinear attention modules (section "Bilinear Attention Modules").

One contract for all of them. A module serves several *roles* ("source", "reference",
"offset"): each role has its own context parameters, while the block-instruction bilinear
matrices are shared by the roles (section "Reference and Offset Distributions": "a separate
attention module A_R with independent context parameters but shared block-instruction bilinear
matrices").

- `scores(role, hidden, word_mask, last, blocks, block_mask)` -> AttentionScores with
  `scores` (B, N) = A(c_i, H) and optionally `word_weights` (B, N, L).
- `sentence(role, hidden, word_mask, last)` -> (B, D_s), the sentence vector the offset MLP reads.

What "own context parameters" is for each module (README "Deviations and choices"):
- cnn: each role has its own convolution filters; h_CNN^role is scored by the shared W_A.
- last-hidden: each role has its own tanh(W_role h_m + b_role); the paper's form
  c_i^T W_A h_m would otherwise give P(R) = P(S).
- dual: each role has its own tanh projection u_t of every h_t; W_word and W_block are shared.
  The offset reads the role's projection of the last hidden state.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

ROLES = ("source", "reference", "offset")


@dataclass
class AttentionScores:
    scores: torch.Tensor  # (B, N), unmasked
    word_weights: torch.Tensor | None = None  # (B, N, L), rows sum to 1 over words


def bilinear(blocks: torch.Tensor, matrix: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
    """c_i^T W s for a sentence vector s (B, D) or a per-block vector s (B, N, D) -> (B, N)."""
    projected = blocks @ matrix  # (B, N, D)
    if context.dim() == 2:
        return torch.einsum("bnd,bd->bn", projected, context)
    return (projected * context).sum(-1)


def _matrix(rows: int, cols: int) -> nn.Parameter:
    return nn.Parameter(nn.init.xavier_uniform_(torch.empty(rows, cols)))


class CnnContext(nn.Module):
    """Kim (2014) convolutions over H, ReLU, max-pool over words: (B, L, D) -> (B, K * F)."""

    def __init__(self, hidden_dim: int, kernel_sizes: list[int], filters: int):
        super().__init__()
        self.convs = nn.ModuleList(
            nn.Conv1d(hidden_dim, filters, k, padding=k // 2) for k in kernel_sizes
        )

    def forward(self, hidden: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        length = hidden.shape[1]
        channels = hidden.transpose(1, 2)  # (B, D, L)
        pooled = []
        for conv in self.convs:
            maps = torch.relu(conv(channels))[..., :length]  # (B, F, L)
            maps = maps.masked_fill(~word_mask[:, None, :], 0.0)  # ReLU >= 0, so 0 never wins wrongly
            pooled.append(maps.amax(dim=-1))  # (B, F)
        return torch.cat(pooled, dim=-1)  # (B, K * F)


class CnnAttention(nn.Module):
    """A(c_i, H) = c_i^T W_A h_CNN, h_CNN from the role's own CNN filters."""

    def __init__(self, hidden_dim: int, block_dim: int, kernel_sizes: list[int], filters: int):
        super().__init__()
        self.contexts = nn.ModuleDict(
            {r: CnnContext(hidden_dim, kernel_sizes, filters) for r in ROLES}
        )
        self.sentence_dim = len(kernel_sizes) * filters
        self.attention_matrix = _matrix(block_dim, self.sentence_dim)  # W_A, shared

    def sentence(self, role, hidden, word_mask, last) -> torch.Tensor:
        return self.contexts[role](hidden, word_mask)  # (B, K * F)

    def scores(self, role, hidden, word_mask, last, blocks, block_mask) -> AttentionScores:
        context = self.sentence(role, hidden, word_mask, last)  # (B, K * F)
        return AttentionScores(bilinear(blocks, self.attention_matrix, context))


class LastHiddenAttention(nn.Module):
    """A(c_i, H) = c_i^T W_A tanh(W_role h_m + b_role)."""

    def __init__(self, hidden_dim: int, block_dim: int):
        super().__init__()
        self.contexts = nn.ModuleDict({r: nn.Linear(hidden_dim, hidden_dim) for r in ROLES})
        self.sentence_dim = hidden_dim
        self.attention_matrix = _matrix(block_dim, hidden_dim)  # W_A, shared

    def sentence(self, role, hidden, word_mask, last) -> torch.Tensor:
        return torch.tanh(self.contexts[role](last))  # (B, D)

    def scores(self, role, hidden, word_mask, last, blocks, block_mask) -> AttentionScores:
        context = self.sentence(role, hidden, word_mask, last)  # (B, D)
        return AttentionScores(bilinear(blocks, self.attention_matrix, context))


class DualAttention(nn.Module):
    """Word-to-block then block-to-instruction attention (equations for a_{i,t}, z_i).

    score(c_i, u_t) = c_i^T W_word u_t;  a_{i,t} = softmax_t;  z_i = sum_t a_{i,t} u_t;
    A(c_i, H) = c_i^T W_block z_i, with u_t = tanh(W_role h_t + b_role).
    """

    def __init__(self, hidden_dim: int, block_dim: int):
        super().__init__()
        self.contexts = nn.ModuleDict({r: nn.Linear(hidden_dim, hidden_dim) for r in ROLES})
        self.sentence_dim = hidden_dim
        self.word_matrix = _matrix(block_dim, hidden_dim)  # W_word, shared
        self.block_matrix = _matrix(block_dim, hidden_dim)  # W_block, shared

    def sentence(self, role, hidden, word_mask, last) -> torch.Tensor:
        return torch.tanh(self.contexts[role](last))  # (B, D)

    def scores(self, role, hidden, word_mask, last, blocks, block_mask) -> AttentionScores:
        words = torch.tanh(self.contexts[role](hidden))  # (B, L, D)
        word_scores = (blocks @ self.word_matrix) @ words.transpose(1, 2)  # (B, N, L)
        word_scores = word_scores.masked_fill(~word_mask[:, None, :], float("-inf"))
        word_weights = torch.softmax(word_scores, dim=-1)  # (B, N, L)
        per_block = word_weights @ words  # (B, N, D): z_i
        return AttentionScores(bilinear(blocks, self.block_matrix, per_block), word_weights)


ATTENTION = {"cnn": CnnAttention, "last-hidden": LastHiddenAttention, "dual": DualAttention}


def build_attention(name: str, hidden_dim: int, block_dim: int, kernel_sizes, filters) -> nn.Module:
    """The registry's only reader of configuration."""
    if name == "cnn":
        return CnnAttention(hidden_dim, block_dim, list(kernel_sizes), filters)
    if name in ATTENTION:
        return ATTENTION[name](hidden_dim, block_dim)
    raise ValueError(f"unknown attention '{name}': use one of {', '.join(ATTENTION)}")
