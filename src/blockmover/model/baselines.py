"""The End-to-End FFN and RNN of Bisk, Yuret & Marcu (NAACL 2016), Table 2's baselines.

Each model is two towers with no shared parameter: one regresses the source block's start
position, the other the target position. A tower encodes the instruction into a sentence vector
s and reads the world only through a soft pointer:

    P(slot) = softmax(W_r s + a_r)          over 20 block slots, from the sentence alone
    reference = sum_i P(slot = i) b_i        a soft reference position
    offset = softmax(W_d s + a_d) D          9 direction units times a learned 9 x 3 map D
    position = reference + offset

Encoders (`ENCODERS`): `ffn` is a one-hot vector per word position, concatenated into one
vector, one fully connected ReLU layer and dropout; `rnn` is a word embedding, one LSTM, its last
hidden state and dropout. Trained with the squared error of both positions (`loss.source:
position` and the expectation loss, which for this head is exactly ||t - (reference + offset)||^2),
Adam, clipping on the RNN's LSTM, and selection by the dev loss (`train.selection: dev_loss`).

Departures from and choices beyond the description (docs/deviations.md):
- Slots. The original put the world in a fixed 3 x 20 matrix padded with -1 and let the softmax
  learn to ignore the padding; here slots beyond the world's blocks are masked (logit -1e9), so
  no probability can fall on them. Worlds of more than `MAX_BLOCKS` (20) blocks are an error.
- The predicted source block is the real block nearest to the predicted source position (the
  original does not say): `source_logits` are minus the squared distances, so argmax = nearest.
- FFN length. The one-hot input has `model.max_words` positions (80, the original's fixed input
  length); words beyond it are dropped (1 train and 2 test instructions of the blank data are
  longer). Padding positions are the zero vector. The layer is computed as a lookup of one row
  per (position, word), which equals the fully connected layer on the concatenated one-hot vector.
- Clipping. The FFN clips no parameter (the original clipped only the RNN); the RNN clips its
  LSTM's, as SourceTargetModel does.
- Xavier-uniform initialisation as for the paper's model (`xavier_init`); for the FFN's one-hot
  layer this is Xavier for a linear layer of max_words * vocabulary inputs.
- Both towers work in block lengths (the world divided by `BLOCK_LENGTH`), like the rest of the
  package.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch
from torch import nn

from blockmover.config import ModelConfig, ModelKind
from blockmover.constants import BLOCK_LENGTH, MAX_BLOCKS
from blockmover.errors import InputError
from blockmover.model.encoders import InstructionEncoder
from blockmover.model.heads import masked_logits
from blockmover.model.output import ModelOutput, xavier_init

SLOTS = MAX_BLOCKS  # the original's world matrix: 3 x 20 coordinates
DIRECTIONS = 9  # the original's direction units


class SentenceEncoder(Protocol):
    """A tower's encoder: words (B, L), lengths (B,) -> sentence (B, dim)."""

    @property
    def dim(self) -> int: ...

    def __call__(self, words: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor: ...

    def clipped_parameters(self) -> list[nn.Parameter]: ...


class OneHotEncoder(nn.Module):
    """FFN encoder: concatenated one-hot words -> ReLU(W x + a) -> dropout: (B, L) -> (B, D)."""

    def __init__(self, vocab_size: int, max_words: int, hidden_dim: int, dropout: float):
        super().__init__()
        self.vocab_size, self.max_words = vocab_size, max_words
        self.table = nn.Embedding(max_words * vocab_size, hidden_dim)  # W: a row per one-hot
        self.bias = nn.Parameter(torch.zeros(hidden_dim))  # a
        self.dropout = nn.Dropout(dropout)
        self.dim = hidden_dim

    def forward(self, words: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        words = words[:, : self.max_words]  # (B, L') with L' <= max_words
        positions = torch.arange(words.shape[1], device=words.device)  # (L',)
        rows = self.table(positions * self.vocab_size + words)  # (B, L', D)
        rows = rows * (words != 0)[..., None]  # padding is the zero vector
        return self.dropout(torch.relu(rows.sum(1) + self.bias))  # (B, D)

    def clipped_parameters(self) -> list[nn.Parameter]:
        return []


class RecurrentEncoder(InstructionEncoder):
    """RNN encoder: embedding -> LSTM -> last hidden state -> dropout: (B, L) -> (B, D).

    The same embedding and LSTM as InstructionEncoder (built by it, so the parameters and their
    names are the same), unpacked for the same reason; only the dropout differs: Bisk et al.'s
    RNN applies it once, to the last state.
    """

    @property
    def dim(self) -> int:
        return self.hidden_dim

    def forward(  # type: ignore[override]  # one state (B, D), not InstructionEncoder's H and h_m
        self, words: torch.Tensor, lengths: torch.Tensor
    ) -> torch.Tensor:
        hidden, _ = self.lstm(self.embedding(words))  # (B, L, D)
        last = hidden[torch.arange(len(words)), lengths.to(words.device) - 1]  # (B, D)
        return self.dropout(last)  # (B, D)

    def clipped_parameters(self) -> list[nn.Parameter]:
        return list(self.lstm.parameters())


def _ffn(cfg: ModelConfig, vocab_size: int) -> SentenceEncoder:
    return OneHotEncoder(vocab_size, cfg.max_words, cfg.hidden_dim, cfg.dropout)


def _rnn(cfg: ModelConfig, vocab_size: int) -> SentenceEncoder:
    return RecurrentEncoder(vocab_size, cfg.embedding_dim, cfg.hidden_dim, cfg.dropout)


ENCODERS: dict[ModelKind, Callable[[ModelConfig, int], SentenceEncoder]] = {
    ModelKind.BISK_FFN: _ffn,
    ModelKind.BISK_RNN: _rnn,
}
"""`model.kind` of a baseline -> its towers' encoder."""


class SlotDirectionHead(nn.Module):
    """Sentence (B, D) and blocks (B, N, 3) -> slot logits (B, N) and offset (B, 3).

    The slot softmax is computed from the sentence alone; the blocks only enter as the values
    it weights. The prediction is `reference(...) + offset`.
    """

    def __init__(self, sentence_dim: int):
        super().__init__()
        self.slots = nn.Linear(sentence_dim, SLOTS)  # W_r, a_r
        self.directions = nn.Linear(sentence_dim, DIRECTIONS)  # W_d, a_d
        self.direction_map = nn.Linear(DIRECTIONS, 3, bias=False)  # D: 9 -> 3

    def forward(
        self, sentence: torch.Tensor, block_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        blocks = block_mask.shape[1]
        if blocks > SLOTS:
            raise InputError(f"the Bisk 2016 baselines read at most {SLOTS} blocks, got {blocks}")
        slot_logits = masked_logits(self.slots(sentence)[:, :blocks], block_mask)  # (B, N)
        directions = torch.softmax(self.directions(sentence), dim=-1)  # (B, 9)
        return slot_logits, self.direction_map(directions)  # (B, N), (B, 3)


def soft_reference(slot_logits: torch.Tensor, blocks: torch.Tensor) -> torch.Tensor:
    """sum_i softmax(slot_logits)_i b_i: (B, N), (B, N, 3) -> (B, 3)."""
    return torch.einsum("bn,bnd->bd", torch.softmax(slot_logits, dim=-1), blocks)


def nearest_block_logits(
    position: torch.Tensor, blocks: torch.Tensor, block_mask: torch.Tensor
) -> torch.Tensor:
    """Minus the squared distance of each block to `position`, padded blocks at -1e9: (B, N)."""
    squared = ((blocks - position[:, None, :]) ** 2).sum(-1)  # (B, N)
    return masked_logits(-squared, block_mask)


class Tower(nn.Module):
    """One of the two separately trained copies: instruction -> one position (B, 3)."""

    def __init__(self, encoder: SentenceEncoder):
        super().__init__()
        self.encoder = encoder
        self.head = SlotDirectionHead(encoder.dim)

    def forward(
        self,
        words: torch.Tensor,
        lengths: torch.Tensor,
        blocks: torch.Tensor,
        block_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> sentence (B, D), slot logits (B, N), offset (B, 3), position (B, 3)."""
        sentence = self.encoder(words, lengths)  # (B, D)
        slot_logits, offset = self.head(sentence, block_mask)  # (B, N), (B, 3)
        return sentence, slot_logits, offset, soft_reference(slot_logits, blocks) + offset


class BiskBaseline(nn.Module):
    """Source tower + target tower, read through the package's ModelOutput contract.

    `expected_target` of the output is the target tower's reference + offset; `source_position`
    is the source tower's prediction and `source_logits` rank blocks by distance to it.
    """

    def __init__(self, cfg: ModelConfig, vocab_size: int):
        super().__init__()
        encoder = ENCODERS[ModelKind(cfg.kind)]
        self.source_tower = Tower(encoder(cfg, vocab_size))
        self.target_tower = Tower(encoder(cfg, vocab_size))
        self.sentence_dim = self.target_tower.encoder.dim
        xavier_init(self)

    def forward(
        self,
        words: torch.Tensor,
        lengths: torch.Tensor,
        world: torch.Tensor,
        block_mask: torch.Tensor,
        labels: torch.Tensor | None = None,
        spelled: torch.Tensor | None = None,
    ) -> ModelOutput:
        """(B, L) ids, (B,) lengths, (B, N, 3) metres, (B, N) mask -> ModelOutput. The
        baselines read no block labels (`labels` and `spelled` are accepted and ignored, as for
        blank blocks)."""
        blocks = world / BLOCK_LENGTH  # (B, N, 3) block lengths
        _, _, _, source_position = self.source_tower(words, lengths, blocks, block_mask)
        sentence, slot_logits, offset, _ = self.target_tower(words, lengths, blocks, block_mask)
        return ModelOutput(
            source_logits=nearest_block_logits(source_position, blocks, block_mask),
            reference_logits=slot_logits,
            offset_mean=offset,
            block_positions=blocks,
            offset_sentence=sentence,
            source_position=source_position,
        )

    def clip_groups(self) -> list[list[nn.Parameter]]:
        """Each tower's clipped parameters (the RNN's LSTM; none for the FFN), a group each."""
        return [
            self.source_tower.encoder.clipped_parameters(),
            self.target_tower.encoder.clipped_parameters(),
        ]

    def parts(self) -> dict[str, nn.Module]:
        """The towers, which the original trained and selected as separate runs."""
        return {"source": self.source_tower, "target": self.target_tower}
