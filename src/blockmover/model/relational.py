"""Beyond the paper: blocks that see each other and the sentence before they are scored.

The paper scores every block on its own features (c_i^T W_A h). Instructions name blocks by their
relations ("the block left of the tower", "the second row from the back", "the one nearest the
centre"), so here the block embeddings c_i pass through a few layers of a small transformer over
the blocks before the paper's bilinear scoring:

    x_i <- x_i + CrossAttention(x_i, H)          blocks read the words (the LSTM states)
    x_i <- x_i + RelationAttention(x_i, x_j, r_ij)  blocks read each other, with pairwise relations
    x_i <- x_i + FFN(x_i)

r_ij are the pairwise offsets b_j - b_i in block lengths, their plane distance, and flags for
"same column", "j directly on i", "j directly under i", "adjacent in the plane". They enter both as
a per-head bias of the attention logits and as an additive term of the values (Shaw et al. 2018).

(`features.relational_features`, `augment.mirror_batch` and `losses.reference_loss` are the
other levers beyond the paper.)
"""

from __future__ import annotations

import torch
from torch import nn

from blockmover.features import pairwise_offsets

RELATION_DIM = 8


def pairwise_relations(world: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) metres -> (B, N, N, RELATION_DIM): r_ij, in block lengths."""
    delta, plane = pairwise_offsets(world)  # (B, N, N, 3), (B, N, N)
    column = (plane < 0.5).to(world.dtype)
    above = column * (delta[..., 1] - 1.0).abs().lt(0.5).to(world.dtype)
    below = column * (delta[..., 1] + 1.0).abs().lt(0.5).to(world.dtype)
    adjacent = (plane - 1.0).abs().lt(0.5).to(world.dtype)
    return torch.cat(
        [
            delta,
            plane[..., None],
            column[..., None],
            above[..., None],
            below[..., None],
            adjacent[..., None],
        ],
        dim=-1,
    )  # (B, N, N, RELATION_DIM)


class RelationLayer(nn.Module):
    """One layer: blocks read the words, then each other with pairwise relations, then an FFN."""

    def __init__(self, dim: int, word_dim: int, heads: int, dropout: float):
        super().__init__()
        self.heads, self.head_dim = heads, dim // heads
        self.norm_words = nn.LayerNorm(dim)
        self.word_query = nn.Linear(dim, dim)
        self.word_key_value = nn.Linear(word_dim, 2 * dim)
        self.word_out = nn.Linear(dim, dim)
        self.norm_blocks = nn.LayerNorm(dim)
        self.query_key_value = nn.Linear(dim, 3 * dim)
        self.relation_bias = nn.Sequential(
            nn.Linear(RELATION_DIM, 32), nn.ReLU(), nn.Linear(32, heads)
        )
        self.relation_value = nn.Linear(RELATION_DIM, dim)
        self.block_out = nn.Linear(dim, dim)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))
        self.dropout = nn.Dropout(dropout)

    def _heads(self, x: torch.Tensor, parts: int) -> tuple[torch.Tensor, ...]:
        """(B, T, parts * C) -> `parts` tensors (B, H, T, d): the heads side by side."""
        batch, length, _ = x.shape
        split = x.view(batch, length, parts, self.heads, self.head_dim)  # (B, T, parts, H, d)
        return tuple(split[:, :, i].transpose(1, 2) for i in range(parts))

    def forward(
        self,
        blocks: torch.Tensor,
        block_mask: torch.Tensor,
        relations: torch.Tensor,
        hidden: torch.Tensor,
        word_mask: torch.Tensor,
    ) -> torch.Tensor:
        """(B, N, C), (B, N), (B, N, N, R), (B, L, D), (B, L) -> (B, N, C).

        The heads' products are batched matrix products over (B, H), the same `bmm` calls an
        einsum of them makes, so the values and gradients are the same bit for bit (a test
        checks this against the einsums), with fewer operations around them.
        """
        batch, count, dim = blocks.shape
        scale = self.head_dim**-0.5
        # Blocks read the words.
        (query,) = self._heads(self.word_query(self.norm_words(blocks)), 1)  # (B, H, N, d)
        key, value = self._heads(self.word_key_value(hidden), 2)  # (B, H, L, d) each
        logits = (query @ key.transpose(2, 3)) * scale  # (B, H, N, L)
        logits = logits.masked_fill(~word_mask[:, None, None, :], float("-inf"))
        weights = torch.softmax(logits, dim=-1)  # (B, H, N, L)
        read = (weights @ value).transpose(1, 2).reshape(batch, count, dim)  # (B, N, C)
        blocks = blocks + self.dropout(self.word_out(read))
        # Blocks read each other.
        query, key, value = self._heads(self.query_key_value(self.norm_blocks(blocks)), 3)
        logits = (query @ key.transpose(2, 3)) * scale  # (B, H, N, N)
        logits = logits + self.relation_bias(relations).permute(0, 3, 1, 2)  # (B, H, N, N)
        logits = logits.masked_fill(~block_mask[:, None, None, :], float("-inf"))
        weights = torch.softmax(logits, dim=-1)  # (B, H, N, N)
        edge = self.relation_value(relations)  # (B, N, N, C)
        edge = edge.view(batch, count, count, self.heads, self.head_dim)  # (B, N, N, H, d)
        read = weights @ value  # (B, H, N, d)
        read = read + torch.einsum("bhij,bijhd->bhid", weights, edge)  # (B, H, N, d)
        read = read.transpose(1, 2).reshape(batch, count, dim)  # (B, N, C)
        blocks = blocks + self.dropout(self.block_out(read))  # (B, N, C)
        return blocks + self.dropout(self.ffn(self.norm_ffn(blocks)))  # (B, N, C)


class RelationEncoder(nn.Module):
    """`layers` RelationLayers over the block embeddings, conditioned on the words."""

    def __init__(self, dim: int, word_dim: int, layers: int, heads: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(
            RelationLayer(dim, word_dim, heads, dropout) for _ in range(layers)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, blocks, block_mask, world, hidden, word_mask) -> torch.Tensor:
        relations = pairwise_relations(world)  # (B, N, N, R)
        for layer in self.layers:
            blocks = layer(blocks, block_mask, relations, hidden, word_mask)
        return self.norm(blocks)  # (B, N, C)
