"""Block features f_{b_i} (paper section "Source Block Selection", "Block Features").

For every block: its 3D coordinates; the Euclidean distance to each of the board's 4 corners and
4 edges (in the table plane, x and z); and one flag, "part of a stack". Computed for a whole
batch at once.

Choices the paper leaves open (docs/deviations.md):
- The board is the square |x|, |z| <= `board_half_extent` (1.0 m by default; block centres in
  the data stay within 0.80 m). Corner and edge distances use that square.
- Features are in metres, which keeps every value within a few units of zero for the sigmoid
  block encoder.
- A block is "part of a stack" when another block sits within half a block length of it in the
  table plane (the one above or below it).
"""

from __future__ import annotations

import torch

from blockmover.config import Features
from blockmover.constants import BLOCK_LENGTH, BOARD_HALF_EXTENT

FEATURE_SETS: dict[Features, int] = {Features.ALL: 12, Features.POSITION: 3}
"""`model.features` -> F, the number of features per block."""


def block_features(
    world: torch.Tensor,
    block_mask: torch.Tensor,
    features: Features | str = Features.ALL,
    board_half_extent: float = BOARD_HALF_EXTENT,
) -> torch.Tensor:
    """(B, N, 3) metres, (B, N) mask -> (B, N, F) with F = 12 ("all") or 3 ("position")."""
    if features not in FEATURE_SETS:
        names = ", ".join(FEATURE_SETS)
        raise ValueError(f"model.features cannot be {features!r}: use one of {names}")
    if features == Features.POSITION:
        return world
    plane = world[..., [0, 2]]  # (B, N, 2): x, z
    half = board_half_extent
    corners = world.new_tensor([[-half, -half], [-half, half], [half, -half], [half, half]])
    to_corners = torch.linalg.vector_norm(plane[:, :, None, :] - corners, dim=-1)  # (B, N, 4)
    to_edges = torch.cat(
        [half - plane, half + plane], dim=-1
    )  # (B, N, 4): right, top, left, bottom
    apart = torch.cdist(plane, plane)  # (B, N, N) horizontal distances
    neighbour = (apart < BLOCK_LENGTH / 2) & block_mask[:, None, :] & block_mask[:, :, None]
    neighbour &= ~torch.eye(world.shape[1], dtype=torch.bool, device=world.device)
    stacked = neighbour.any(dim=-1, keepdim=True).to(world.dtype)  # (B, N, 1)
    feats = torch.cat([world, to_corners, to_edges, stacked], dim=-1)  # (B, N, 12)
    return feats * block_mask[..., None]


RELATIONAL_FEATURES = 7


def pairwise_offsets(world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, N, 3) metres -> b_j - b_i (B, N, N, 3) in block lengths, and its plane (x, z) length
    (B, N, N): what the relational features and the relation layers read."""
    blocks = world / BLOCK_LENGTH  # (B, N, 3)
    delta = blocks[:, None, :, :] - blocks[:, :, None, :]  # (B, N, N, 3): b_j - b_i
    return delta, torch.linalg.vector_norm(delta[..., [0, 2]], dim=-1)  # (B, N, N, 3), (B, N, N)


def relational_features(world: torch.Tensor, block_mask: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) metres, (B, N) mask -> (B, N, 7): features the paper's twelve lack (beyond the
    paper, `model.relational_features`), for "the second from the left", "the tower", "the middle".

    Ranks along x and z are the fraction of the world's other blocks with a smaller coordinate
    (0 = leftmost / nearest the bottom of the image, 1 = rightmost / top); level is the height in
    blocks; column height counts the blocks in the block's column; top flags the highest block of
    its column; centre is the plane distance to (0, 0) in block lengths / 4; the last is the rank
    along y (height among the world's blocks).
    """
    blocks = world / BLOCK_LENGTH  # (B, N, 3)
    pair = block_mask[:, None, :] & block_mask[:, :, None]  # (B, N, N)
    others = pair.sum(-1).clamp(min=2).to(world.dtype) - 1  # (B, N)
    delta, plane = pairwise_offsets(world)  # (B, N, N, 3), (B, N, N)
    smaller = (delta < -0.5) & pair[..., None]  # (B, N, N, 3): b_j clearly below b_i
    rank = smaller.sum(2).to(world.dtype) / others[..., None]  # (B, N, 3)
    column = (plane < 0.5) & pair  # includes the block itself
    column_height = column.sum(-1).to(world.dtype)  # (B, N)
    higher = (column & (delta[..., 1] > 0.5)).any(-1)  # (B, N): something on top
    level = (blocks[..., 1] - 0.5).round()  # (B, N): 0 on the table
    centre = torch.linalg.vector_norm(blocks[..., [0, 2]], dim=-1) / 4  # (B, N)
    feats = torch.stack(
        [
            rank[..., 0],
            rank[..., 2],
            level,
            column_height,
            (~higher).to(world.dtype),
            centre,
            rank[..., 1],
        ],
        dim=-1,
    )  # (B, N, 7)
    return feats * block_mask[..., None]


COUNT_FEATURES = 16
COUNT_CLASSES = 4  # 0, 1, 2, 3 or more


def count_features(world: torch.Tensor, block_mask: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) metres, (B, N) mask -> (B, N, 16): for "the second block from the left" (beyond
    the paper, `model.count_features`). For each of the directions -x, +x, -z, +z (left, right,
    bottom and top of the board), how many clear blocks on the table lie more than half a block
    beyond the block that way, one-hot over 0, 1, 2 and 3 or more. Clear blocks on the table are
    the blocks the probe set describes (`probes._clear`), so block i is "the second from the left"
    of the probes exactly when its left count is 1 among them.
    """
    delta, plane = pairwise_offsets(world)  # (B, N, N, 3) b_j - b_i, (B, N, N)
    pair = block_mask[:, None, :] & block_mask[:, :, None]  # (B, N, N)
    column = (plane < 0.5) & pair  # (B, N, N), the block itself included
    covered = (column & (delta[..., 1] > 0.5)).any(-1)  # (B, N): something on top
    on_table = world[..., 1] < BLOCK_LENGTH  # (B, N)
    clear = block_mask & on_table & ~covered  # (B, N)
    counted = pair & clear[:, None, :]  # (B, N, N): b_j counts for b_i
    beyond = torch.stack(
        [delta[..., 0] < -0.5, delta[..., 0] > 0.5, delta[..., 2] < -0.5, delta[..., 2] > 0.5],
        dim=-1,
    )  # (B, N, N, 4)
    counts = (beyond & counted[..., None]).sum(2).clamp(max=COUNT_CLASSES - 1)  # (B, N, 4)
    one_hot = torch.nn.functional.one_hot(counts, COUNT_CLASSES).to(world.dtype)  # (B, N, 4, 4)
    return one_hot.flatten(2) * block_mask[..., None]  # (B, N, 16)


GOLD_OFFSETS = (
    (0.0, 1.0, 0.0),
    (1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0),
    (0.0, 0.0, 1.0),
    (0.0, 0.0, -1.0),
)
"""Block lengths: where a target stands against the block it was placed by (on it, or beside it)."""
GOLD_TOLERANCE = 0.25  # block lengths


def gold_references(
    world: torch.Tensor, target: torch.Tensor, source: torch.Tensor, block_mask: torch.Tensor
) -> torch.Tensor:
    """(B, N, 3), (B, 3) metres, (B,), (B, N) -> (B, N) bool: the gold reference blocks, those
    other than the source that the target touches: target - block within GOLD_TOLERANCE of
    (0, +1, 0), (+-1, 0, 0) or (0, 0, +-1) block lengths. An instruction may have none."""
    delta = (target[:, None, :] - world) / BLOCK_LENGTH  # (B, N, 3)
    offsets = world.new_tensor(GOLD_OFFSETS)  # (5, 3)
    near = torch.linalg.vector_norm(delta[:, :, None, :] - offsets, dim=-1)  # (B, N, 5)
    gold = (near <= GOLD_TOLERANCE).any(-1) & block_mask  # (B, N)
    gold[torch.arange(len(source), device=source.device), source] = False
    return gold
