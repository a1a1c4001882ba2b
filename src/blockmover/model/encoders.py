"""Instruction and block encoders (section "Source Block Selection").

h_t = LSTM(h_{t-1}, W_W w_t), with dropout before and after the LSTM ("Regularization");
c_i = sigmoid(W_B f_{b_i} + a).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence


class InstructionEncoder(nn.Module):
    """Word embedding + one-layer LSTM over a padded batch (packed, so padding is invisible)."""

    def __init__(self, vocab_size: int, embedding_dim: int, hidden_dim: int, dropout: float):
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, embedding_dim, padding_idx=0)
        self.lstm = nn.LSTM(embedding_dim, hidden_dim, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.hidden_dim = hidden_dim

    def forward(self, words: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L) ids, (B,) lengths -> hidden states H (B, L, D) zero at padding, last h_m (B, D)."""
        embedded = self.dropout(self.embedding(words))  # (B, L, E)
        packed = pack_padded_sequence(embedded, lengths.cpu(), batch_first=True, enforce_sorted=False)
        out, (last, _) = self.lstm(packed)
        hidden, _ = pad_packed_sequence(out, batch_first=True, total_length=words.shape[1])
        return self.dropout(hidden), self.dropout(last[-1])  # (B, L, D), (B, D)


class BlockEncoder(nn.Module):
    """c_i = sigmoid(W_B f_{b_i} + a): (B, N, F) -> (B, N, C)."""

    def __init__(self, feature_dim: int, block_dim: int):
        super().__init__()
        self.linear = nn.Linear(feature_dim, block_dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.linear(features))  # (B, N, C)
