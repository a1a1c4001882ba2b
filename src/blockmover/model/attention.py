"""The three bilinear attention modules (section "Bilinear Attention Modules").

One contract for all of them: `forward(hidden, word_mask, last, blocks)` -> AttentionOutput with
the source scores A_S(c_i, H) and reference scores A_R(c_i, H), both (B, N), and the sentence
vector the offset MLP reads (B, D_s). Three *roles* ("source", "reference", "offset") each have
their own context parameters, while the block-instruction bilinear matrices are shared by the
source and reference roles (section "Reference and Offset Distributions": "a separate attention
module A_R with independent context parameters but shared block-instruction bilinear matrices").
The roles' context parameters are stored side by side in one layer so that one matrix product
serves all three.

`forward(..., roles)` may ask for a subset of the roles (non-joint training's two models each use
only their own): the outputs of roles not asked for are None. The CNN module, whose convolutions
are most of a training step's time, then computes only the asked roles' filters; the others
compute every role and drop the rest (their role work is a few small matrix products).

What "own context parameters" is for each module (docs/deviations.md):
- cnn: each role has its own convolution filters; h_CNN^role is scored by the shared W_A and
  h_CNN^offset feeds the offset MLP (the paper's mu_o = W_2 sigma(W_1 h_CNN + a_1) + a_2).
- last-hidden: each role has its own tanh(W_role h_m + b_role); the paper's bare c_i^T W_A h_m
  would otherwise give P(R) = P(S). `model.last_hidden_context: paper` keeps the bare h_m for
  the source and the offset and gives only the reference a (linear) context of its own.
- dual: each role has its own tanh projection u_t = tanh(W_role h_t + b_role) of every hidden
  state; W_word and W_block are shared. The offset reads its role's projection of h_m.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, cast

import torch
import torch.nn.functional as F
from torch import nn

from blockmover.config import Attention, LastHiddenContext, ModelConfig

ROLES = ("source", "reference", "offset")


@dataclass
class AttentionOutput:
    """None marks a role that `forward` was not asked for."""

    source_scores: torch.Tensor | None  # (B, N), before masking
    reference_scores: torch.Tensor | None  # (B, N)
    sentence: torch.Tensor | None  # (B, D_s): the offset role's sentence vector
    source_word_weights: torch.Tensor | None = None  # (B, N, L): a_{i,t}, dual attention only
    reference_word_weights: torch.Tensor | None = None


class AttentionModule(Protocol):
    """The contract of every `model.attention` (an nn.Module; `ATTENTION` builds them).

    forward: hidden states H (B, L, D) zero at padding, word_mask (B, L), the last state h_m
    (B, D), block vectors c_i (B, N, C), and the roles asked for -> AttentionOutput; the
    sentence vector has `sentence_dim` features.
    """

    sentence_dim: int

    def __call__(
        self,
        hidden: torch.Tensor,
        word_mask: torch.Tensor,
        last: torch.Tensor,
        blocks: torch.Tensor,
        roles: tuple[str, ...] = ROLES,
    ) -> AttentionOutput: ...


def bilinear(blocks: torch.Tensor, matrix: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
    """c_i^T W s for a sentence vector s (B, D) or one vector per block s (B, N, D) -> (B, N)."""
    projected = blocks @ matrix  # (B, N, D)
    if context.dim() == 2:
        return torch.einsum("bnd,bd->bn", projected, context)
    return (projected * context).sum(-1)


def check_roles(roles: tuple[str, ...]) -> None:
    unknown = [role for role in roles if role not in ROLES]
    if unknown or not roles:
        raise ValueError(f"attention roles must be some of {', '.join(ROLES)}, not {roles}")


def role_rows(roles: tuple[str, ...], size: int) -> torch.Tensor | None:
    """Indices of `roles`' rows in a layer that stores ROLES side by side, `size` rows each;
    None when all of ROLES are asked for in order (the whole layer)."""
    check_roles(roles)
    if tuple(roles) == ROLES:
        return None
    starts = [ROLES.index(role) * size for role in roles]
    return torch.cat([torch.arange(start, start + size) for start in starts])  # (roles * size,)


def score_roles(
    blocks: torch.Tensor, matrix: torch.Tensor, contexts: dict[str, torch.Tensor]
) -> AttentionOutput:
    """Source and reference scores c_i^T W h^role through the shared matrix, and the offset
    role's sentence vector, for the roles in `contexts` (role -> (B, D_s))."""

    def score(role: str) -> torch.Tensor | None:
        return bilinear(blocks, matrix, contexts[role]) if role in contexts else None

    return AttentionOutput(score("source"), score("reference"), contexts.get("offset"))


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
        # `fuse`: weight (width * D, C), bias (C,), the window's left padding and width.
        self.fused: tuple[torch.Tensor, torch.Tensor, int, int] | None = None

    def fuse(self) -> None:
        """For prediction only (ours): every convolution as one matrix product.

        Each kernel's weights stand zero-padded in one window of the widest kernel's width, so
        one im2col of H and one product give every filter of every kernel size: the same sums
        with zero terms added, so the same values up to float rounding (about 1e-6), and on a
        CPU faster than one convolution per kernel size (docs/speed.md). Training never uses
        it: `train()` drops it, and `blockmover.predict.load_run` fuses a model it loads."""
        convs = cast("list[nn.Conv1d]", list(self.convs))
        left = max(c.kernel_size[0] // 2 for c in convs)  # the widest left padding
        width = max(left - c.kernel_size[0] // 2 + c.kernel_size[0] for c in convs)
        with torch.no_grad():
            blocks = []
            for conv in convs:
                k = conv.kernel_size[0]
                start = left - k // 2  # where this kernel's taps sit in the window
                window = conv.weight.new_zeros(conv.out_channels, conv.in_channels, width)
                window[..., start : start + k] = conv.weight  # (C_k, D, width)
                blocks.append(window)
            weight = torch.cat(blocks).permute(2, 1, 0).reshape(-1, sum(len(b) for b in blocks))
            bias = torch.cat([cast(torch.Tensor, c.bias) for c in convs])
        self.fused = (weight.contiguous(), bias, left, width)

    def train(self, mode: bool = True) -> CnnAttention:
        if mode:
            self.fused = None  # weights about to change: the fused copy would go stale
        return super().train(mode)

    def _fused_contexts(self, hidden: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        """`contexts` of every role through the fused product: (B, L, D) -> (B, roles, K * F)."""
        weight, bias, left, width = cast("tuple[torch.Tensor, torch.Tensor, int, int]", self.fused)
        batch, length, dim = hidden.shape
        padded = F.pad(hidden, (0, 0, left, width - 1 - left))  # (B, L + width - 1, D)
        windows = padded.unfold(1, width, 1).transpose(2, 3)  # (B, L, width, D)
        columns = windows.reshape(batch * length, width * dim)  # (B L, width D)
        maps = torch.addmm(bias, columns, weight).view(batch, length, -1)  # (B, L, K * roles * F)
        maps = maps.masked_fill_(~word_mask[..., None], float("-inf"))
        pooled = maps.amax(dim=1).view(batch, len(self.convs), len(ROLES), self.filters)
        return torch.relu(pooled.transpose(1, 2).reshape(batch, len(ROLES), -1))

    def contexts(
        self, hidden: torch.Tensor, word_mask: torch.Tensor, roles: tuple[str, ...] = ROLES
    ) -> torch.Tensor:
        """(B, L, D) -> (B, roles, K * F): h_CNN for each of `roles`, from their filters only.

        max_t ReLU(m_t) over the real words is computed as ReLU(max_t m_t), padding set to -inf
        in place: ReLU is monotone, so the values are the same bit for bit and so are the
        gradients (ties split alike), with two fewer passes over the (B, roles * F, L) maps.
        """
        if self.fused is not None and not self.training and tuple(roles) == ROLES:
            return self._fused_contexts(hidden, word_mask)
        batch, length, _ = hidden.shape
        # Contiguous once here, not once inside each convolution.
        channels = hidden.transpose(1, 2).contiguous()  # (B, D, L)
        rows = role_rows(roles, self.filters)
        padding = ~word_mask[:, None, :]  # (B, 1, L)
        pooled = []
        for conv in cast("list[nn.Conv1d]", self.convs):
            if rows is None:
                maps = conv(channels)  # (B, roles * F, L + 1 or L)
            else:
                bias = cast(torch.Tensor, conv.bias)  # every Conv1d here has a bias
                maps = F.conv1d(channels, conv.weight[rows], bias[rows], padding=conv.padding)
            # The convolution keeps its input, not its output, for backward: in place is safe.
            maps = maps[..., :length].masked_fill_(padding, float("-inf"))  # (B, roles * F, L)
            pooled.append(maps.amax(dim=-1).view(batch, len(roles), self.filters))
        return torch.relu(torch.cat(pooled, dim=-1))  # (B, roles, K * F)

    def forward(
        self,
        hidden: torch.Tensor,
        word_mask: torch.Tensor,
        last: torch.Tensor,
        blocks: torch.Tensor,
        roles: tuple[str, ...] = ROLES,
    ) -> AttentionOutput:
        context = self.contexts(hidden, word_mask, roles)  # (B, roles, K * F)
        contexts = dict(zip(roles, context.unbind(1), strict=True))  # role -> (B, K * F)
        return score_roles(blocks, self.attention_matrix, contexts)


def tanh_contexts(layer: nn.Linear, last: torch.Tensor) -> dict[str, torch.Tensor]:
    """Ours: every role reads tanh(W_role h_m + b_role), the roles side by side in `layer`."""
    context = torch.tanh(layer(last)).view(len(last), len(ROLES), -1)  # (B, roles, D)
    return {role: context[:, i] for i, role in enumerate(ROLES)}


def paper_contexts(layer: nn.Linear, last: torch.Tensor) -> dict[str, torch.Tensor]:
    """The equation as written, A(c_i, H) = c_i^T W_A h_m, for the source; the reference's
    "independent context parameters" are one linear map W_R h_m + b_R (`layer`), without which
    P(R) would equal P(S); the offset MLP reads h_m as the CNN's reads h_CNN."""
    return {"source": last, "reference": layer(last), "offset": last}  # each (B, D)


LAST_HIDDEN_CONTEXTS: dict[
    LastHiddenContext, tuple[int, Callable[[nn.Linear, torch.Tensor], dict[str, torch.Tensor]]]
] = {
    LastHiddenContext.TANH: (len(ROLES), tanh_contexts),
    LastHiddenContext.PAPER: (1, paper_contexts),
}
"""`model.last_hidden_context` -> (roles stored in the context layer, the role vectors)."""


class LastHiddenAttention(nn.Module):
    """A(c_i, H) = c_i^T W_A s_role, s_role = tanh(W_role h_m + b_role) (ours, the default) or
    the paper's bare h_m for the source (`model.last_hidden_context`)."""

    def __init__(
        self,
        hidden_dim: int,
        block_dim: int,
        context: LastHiddenContext = LastHiddenContext.TANH,
    ):
        super().__init__()
        stored, self.role_contexts = LAST_HIDDEN_CONTEXTS[LastHiddenContext(context)]
        self.context = nn.Linear(hidden_dim, stored * hidden_dim)  # stored roles side by side
        self.sentence_dim = hidden_dim
        self.attention_matrix = _matrix(block_dim, hidden_dim)  # W_A, shared

    def forward(
        self,
        hidden: torch.Tensor,
        word_mask: torch.Tensor,
        last: torch.Tensor,
        blocks: torch.Tensor,
        roles: tuple[str, ...] = ROLES,
    ) -> AttentionOutput:
        check_roles(roles)
        every = self.role_contexts(self.context, last)  # role -> (B, D)
        return score_roles(blocks, self.attention_matrix, {role: every[role] for role in roles})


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

    def _role(
        self, blocks: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        word_scores = (blocks @ self.word_matrix) @ words.transpose(1, 2)  # (B, N, L)
        word_scores = word_scores.masked_fill(~word_mask[:, None, :], float("-inf"))
        word_weights = torch.softmax(word_scores, dim=-1)  # (B, N, L): a_{i,t}
        per_block = word_weights @ words  # (B, N, D): z_i
        return bilinear(blocks, self.block_matrix, per_block), word_weights

    def forward(
        self,
        hidden: torch.Tensor,
        word_mask: torch.Tensor,
        last: torch.Tensor,
        blocks: torch.Tensor,
        roles: tuple[str, ...] = ROLES,
    ) -> AttentionOutput:
        check_roles(roles)
        batch, length, dim = hidden.shape
        words = torch.tanh(self.context(hidden)).view(
            batch, length, len(ROLES), dim
        )  # (B, L, roles, D)
        source, source_weights = self._role(blocks, words[:, :, 0], word_mask)
        reference, reference_weights = self._role(blocks, words[:, :, 1], word_mask)
        offset_weight = self.context.weight[2 * dim :]  # the offset role's rows
        offset_bias = self.context.bias[2 * dim :]
        sentence = torch.tanh(last @ offset_weight.T + offset_bias)  # (B, D)

        def asked(role: str, value: torch.Tensor) -> torch.Tensor | None:
            return value if role in roles else None

        return AttentionOutput(
            asked("source", source),
            asked("reference", reference),
            asked("offset", sentence),
            asked("source", source_weights),
            asked("reference", reference_weights),
        )


ATTENTION: dict[Attention, Callable[[ModelConfig], AttentionModule]] = {
    Attention.CNN: lambda cfg: CnnAttention(
        cfg.hidden_dim, cfg.block_dim, list(cfg.cnn_kernel_sizes), cfg.cnn_filters
    ),
    Attention.LAST_HIDDEN: lambda cfg: LastHiddenAttention(
        cfg.hidden_dim, cfg.block_dim, cfg.last_hidden_context
    ),
    Attention.DUAL: lambda cfg: DualAttention(cfg.hidden_dim, cfg.block_dim),
}
"""`model.attention` -> the module it builds from the model config; add a variant here."""


def fuse_for_prediction(model: nn.Module) -> None:
    """Every CnnAttention of `model` fused (`CnnAttention.fuse`): a loaded model that predicts.
    The model's parameters are left as they are; `model.train()` undoes it."""
    for module in model.modules():
        if isinstance(module, CnnAttention):
            module.fuse()


def build_attention(cfg: ModelConfig) -> AttentionModule:
    """The attention module `cfg.attention` names (the registry's only reader of the config)."""
    return ATTENTION[Attention(cfg.attention)](cfg)
