"""Source classifier, reference distribution, Gaussian offset (section "Target Position Prediction").

P(S = b_i | I) ∝ exp(A_S(c_i, H)); P(R = b_i | I) ∝ exp(A_R(c_i, H));
O ~ N(mu_o, sigma^2 I) with mu_o = W_2 sigmoid(W_1 s + a_1) + a_2.
"""

from __future__ import annotations

import torch
from torch import nn

NEG_INF = -1e9  # finite, so a fully padded row never produces NaN


def masked_logits(scores: torch.Tensor, block_mask: torch.Tensor) -> torch.Tensor:
    """(B, N) scores -> (B, N) logits with padded blocks at -1e9."""
    return scores.masked_fill(~block_mask, NEG_INF)


class OffsetHead(nn.Module):
    """The offset mean mu_o (B, 3), in block lengths, from a sentence vector (B, D)."""

    def __init__(self, sentence_dim: int, hidden: int):
        super().__init__()
        self.hidden = nn.Linear(sentence_dim, hidden)  # W_1, a_1
        self.out = nn.Linear(hidden, 3)  # W_2, a_2

    def forward(self, sentence: torch.Tensor) -> torch.Tensor:
        return self.out(torch.sigmoid(self.hidden(sentence)))  # (B, 3)
