"""Instruction and block encoders (section "Source Block Selection").

h_t = LSTM(h_{t-1}, W_W w_t), with dropout before and after the LSTM ("Regularization");
c_i = sigmoid(W_B f_{b_i} + a).
"""

from __future__ import annotations

import torch
from torch import nn


class InstructionEncoder(nn.Module):
    """Word embedding + one-layer LSTM over a padded batch.

    The LSTM runs left to right over the padded batch without packing: trailing padding cannot
    change the states at real words, so zeroing H at padding and reading h_m at each
    instruction's own last word is exact, and faster on a CPU than packed sequences.
    """

    def __init__(self, vocab_size: int, embedding_dim: int, hidden_dim: int, dropout: float):
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, embedding_dim, padding_idx=0)
        self.lstm = nn.LSTM(embedding_dim, hidden_dim, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.hidden_dim = hidden_dim

    def forward(
        self, words: torch.Tensor, lengths: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L) ids, (B,) lengths -> hidden states H (B, L, D) zero at padding, last h_m (B, D)."""
        embedded = self.dropout(self.embedding(words))  # (B, L, E)
        hidden, _ = self.lstm(embedded)  # (B, L, D)
        hidden = hidden * (words != 0)[..., None]  # zero at padding
        last = hidden[torch.arange(len(words)), lengths.to(words.device) - 1]  # (B, D): h_m
        return self.dropout(hidden), self.dropout(last)  # (B, L, D), (B, D)


class BlockEncoder(nn.Module):
    """c_i = sigmoid(W_B f_{b_i} + a): (B, N, F) -> (B, N, C)."""

    def __init__(self, feature_dim: int, block_dim: int):
        super().__init__()
        self.linear = nn.Linear(feature_dim, block_dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.linear(features))  # (B, N, C)
