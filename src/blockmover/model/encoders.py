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
    """c_i = sigmoid(W_B f_{b_i} + a): (B, N, F) -> (B, N, C); `extra` (B, N, C) is added
    inside the sigmoid (a labeled block's label term, `LabelEncoder`)."""

    def __init__(self, feature_dim: int, block_dim: int):
        super().__init__()
        self.linear = nn.Linear(feature_dim, block_dim)

    def forward(self, features: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        if extra is None:
            return torch.sigmoid(self.linear(features))  # (B, N, C)
        return torch.sigmoid(self.linear(features) + extra)  # (B, N, C)


class LabelEncoder(nn.Module):
    """Beyond the paper: what a labeled block ("Heineken", "7") adds to its embedding c_i.

    The label meets the sentence through the sentence's own word representations. Its tokens
    are looked up in the instruction encoder's word embedding (so the block and the word
    "heineken" start from one vector), and the block reads the LSTM states h_t at the words of
    the sentence that spell its label: "move Heineken left of HP" gives the Heineken block the
    state after "move" and the HP block the state after "left of", which is what tells the
    mover from the reference. With a learned vector for "named at all":

        l_i = W_H mean_{t: w_t in label_i} h_t + W_E mean_k e(label_ik) + u [label_i named]

    A blank block (all label ids PAD) gets l_i = 0, so c_i is the paper's.
    """

    def __init__(self, embedding_dim: int, hidden_dim: int, block_dim: int):
        super().__init__()
        self.from_states = nn.Linear(hidden_dim, block_dim, bias=False)  # W_H
        self.from_words = nn.Linear(embedding_dim, block_dim, bias=False)  # W_E
        self.named = nn.Parameter(torch.zeros(block_dim))  # u

    def forward(
        self,
        labels: torch.Tensor,
        words: torch.Tensor,
        hidden: torch.Tensor,
        embedding: nn.Embedding,
        spelled: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(B, N, K) label ids (PAD-padded), (B, L) sentence ids, (B, L, D) states, optional
        (B, N, L) words that spell each label (`model.label_spelling: loose`; None: the words
        whose ids are the label's) -> (B, N, C)."""
        real = labels != 0  # (B, N, K)
        if spelled is None:
            matches = (words[:, None, None, :] == labels[..., None]) & real[..., None]  # (B,N,K,L)
            spelled = matches.any(2)  # (B, N, L)
        at = spelled.to(hidden.dtype)  # (B, N, L): word t spells block i's label
        count = at.sum(-1, keepdim=True)  # (B, N, 1)
        states = torch.einsum("bnl,bld->bnd", at, hidden) / count.clamp(min=1)  # (B, N, D)
        vectors = embedding(labels) * real[..., None]  # (B, N, K, E)
        vector = vectors.sum(2) / real.sum(-1, keepdim=True).clamp(min=1)  # (B, N, E)
        named = (count > 0).to(hidden.dtype)  # (B, N, 1)
        return self.from_states(states) + self.from_words(vector) + named * self.named
