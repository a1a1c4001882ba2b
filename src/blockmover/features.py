"""Block features f_{b_i} (paper section "Source Block Selection", "Block Features").

For every block: its 3D coordinates; the Euclidean distance to each of the board's 4 corners and
4 edges (in the table plane, x and z); and one flag, "part of a stack". Computed for a whole
batch at once.

Choices the paper leaves open (README "Deviations and choices"):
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
