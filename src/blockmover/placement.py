"""Placement: the nearest pose a block can occupy, a step after the model.

The model's target (the paper's t = R + O) is a point in space, and nothing makes it a place a
block can go: the expectation read-out averages the candidate references, so a doubt between two
blocks puts the target between them, in mid-air or inside a third block. Placement moves the raw
target to the nearest pose the moved block can take in the start world *without the source* (the
source leaves its place when it is picked up). The paper's metrics stay on the raw target;
placement is what a person, a robot or the page needs.

The rule (s the block length, y0 the table height, E the board's half extent; metres):

- A block *overlaps the footprint* of a pose (x, z) when |x - x_j| < s and |z - z_j| < s: the two
  squares share area (blocks that only touch do not overlap).
- A block is lowered from above and stops on the first thing it meets: at (x, z) its height is
  h(x, z) = max(y0, max of y_j + s over the blocks j overlapping the footprint). So a placed block
  overlaps nothing: everything under its footprint is below it.
- It must not topple: above the table, its centre lies over the top face of a block it rests on
  (|x - x_j| <= s/2 and |z - z_j| <= s/2 for a block j whose top y_j + s is within a quarter block
  of h). On the table it stands anywhere.
- It stays on the board: |x|, |z| <= E - s/2, the whole block inside the board.

*Nearest* is the smallest Euclidean distance in 3D from the raw target to the pose
(x, h(x, z), z). Ties (distances within a nanometre of the smallest) go to the lowest pose, then
the smallest x, then the smallest z, so that the answer never depends on the order of the
blocks.

The answer is exact, not a search on a grid of the board: the poses of one height form a union of
rectangles bounded by the lines x = x_j ± s (a footprint), x = x_j ± s/2 (a top face) and the
board's edges, and likewise in z; the point of such a region nearest the target is the target's
own (x, z) clipped to the board, or lies on those lines, at one of their crossings or where the
perpendicular from the target meets one. So the candidates are every pair (x, z) with x among
{clipped target x, x_j ± s, x_j ± s/2, ±(E - s/2)} and z alike: (4N + 3)^2 poses for N blocks,
each scored by the rule above, vectorised over the batch and the candidates. A set of blocks (those
a footprint overlaps, those whose top face holds a centre) is one integer of bits, so that a pose
is scored by a few operations on integers rather than one per block.

`occupiable` is the looser test a finished prediction is judged by: a height within a quarter
block of what stands under its footprint (or of the table), and no block overlapped by more than a
quarter block in x and z at its level. Every placed pose passes it; a gold target does too.

The table height is a parameter: the blank data's blocks stand at `constants.TABLE_Y` on the
table, other releases at other heights.
"""

from __future__ import annotations

import numpy as np

from blockmover.constants import BLOCK_LENGTH, BOARD_HALF_EXTENT, TABLE_Y

__all__ = ["INSIDE", "MAX_PLACED_BLOCKS", "TIE_METRES", "occupiable", "place", "without_source"]

TIE_METRES = 1e-9
"""Metres: distances within this of the smallest are a tie (the tie rule decides between them):
float rounding, not geometry."""

INSIDE = 1e-6
"""Metres: candidates on a boundary are taken this far to its allowed side (clear of a footprint,
within a top face or the board), so that a placed pose keeps to the rule in any floating-point
arithmetic that checks it; the pose found is nearest to within this."""

_CHUNK_ELEMENTS = 2**22
"""About this many (example, candidate) elements are scored at once: memory stays in the tens of
megabytes for a whole split."""

MAX_PLACED_BLOCKS = 52
"""The most blocks a world may have for `place`: a set of blocks is one integer of bits, which
stays exact as a float64 (it has 53 bits)."""


def without_source(block_mask: np.ndarray, source: np.ndarray) -> np.ndarray:
    """block_mask (B, N) bool with each row's `source` (B,) block taken out: the world the moved
    block is placed in."""
    mask = np.array(block_mask, dtype=bool, copy=True)
    mask[np.arange(len(mask)), np.asarray(source, dtype=np.int64)] = False
    return mask


def place(
    world: np.ndarray,
    block_mask: np.ndarray,
    target: np.ndarray,
    table_y: float = TABLE_Y,
    *,
    block_length: float = BLOCK_LENGTH,
    board_half_extent: float = BOARD_HALF_EXTENT,
) -> np.ndarray:
    """The nearest pose a block can occupy (the module's rule) for each raw target.

    world (B, N, 3) metres, block_mask (B, N) bool (False: padding, and the moved block itself:
    `without_source`), target (B, 3) metres -> (B, 3) float64 metres. A target that is not finite
    gives NaN (there is nothing to be near).
    """
    world = np.asarray(world, dtype=np.float64)
    mask = np.asarray(block_mask, dtype=bool)
    target = np.asarray(target, dtype=np.float64)
    size, blocks = mask.shape
    placed = np.full((size, 3), np.nan)
    if size == 0:
        return placed
    if blocks > MAX_PLACED_BLOCKS:
        raise ValueError(f"placement takes at most {MAX_PLACED_BLOCKS} blocks, not {blocks}")
    candidates = 4 * blocks + 3  # along each axis
    per_example = candidates * (candidates + blocks)
    step = max(1, _CHUNK_ELEMENTS // per_example)
    for start in range(0, size, step):  # chunks of examples, for memory: never one at a time
        rows = slice(start, start + step)
        placed[rows] = _place(
            world[rows], mask[rows], target[rows], table_y, block_length, board_half_extent
        )
    return placed


def _place(
    world: np.ndarray,
    mask: np.ndarray,
    target: np.ndarray,
    table_y: float,
    s: float,
    extent: float,
) -> np.ndarray:
    """`place` on one chunk."""
    limit = extent - s / 2  # the farthest a block's centre may be from the board's centre
    blocks = np.where(mask[..., None], world, np.nan)  # (B, N, 3); absent blocks are NaN
    bx, by, bz = blocks[..., 0], blocks[..., 1], blocks[..., 2]  # (B, N) each
    top = by + s  # (B, N): where a block resting on block j stands

    def axis(coord: np.ndarray, aim: np.ndarray) -> np.ndarray:
        """Candidate values along one axis (B, 4N + 3): the clipped target, the footprint and
        top-face lines of every block, the board's two edges."""
        own = np.clip(aim, -limit, limit)[:, None]  # (B, 1)
        edge = limit - INSIDE
        edges = np.broadcast_to(np.array([-edge, edge]), (len(aim), 2))  # (B, 2)
        clear, face = s + INSIDE, s / 2 - INSIDE
        lines = [coord - clear, coord + clear, coord - face, coord + face]  # 4 x (B, N)
        return np.concatenate([own, *lines, edges], axis=1)

    cx, cz = axis(bx, target[:, 0]), axis(bz, target[:, 2])  # (B, X), (B, Z)
    # Per axis, which blocks a candidate's footprint overlaps and which top faces hold its
    # centre (NaN compares False: absent blocks and their candidates drop out), each set of
    # blocks one integer of bits: bit n is block n in the order of their tops, lowest first.
    lowest_first = np.argsort(np.where(np.isnan(top), -np.inf, top), axis=1, kind="stable")
    bx, bz, top = (np.take_along_axis(v, lowest_first, 1) for v in (bx, bz, top))  # (B, N)
    dx = np.abs(cx[:, :, None] - bx[:, None, :])  # (B, X, N)
    dz = np.abs(cz[:, :, None] - bz[:, None, :])  # (B, Z, N)
    over = _bits(dx < s)[:, :, None] & _bits(dz < s)[:, None, :]  # (B, X, Z): footprints
    held = _bits(dx <= s / 2)[:, :, None] & _bits(dz <= s / 2)[:, None, :]  # top faces
    # The highest bit set is the highest top under the footprint (exact: fewer than 53 bits).
    highest = np.frexp(over.astype(np.float64))[1] - 1  # (B, X, Z); -1: no block under it
    # h(x, z) is one of max(top_k, y0) or y0 alone (k = N); the blocks whose top lies within a
    # quarter block of each such height, as bits.
    size, blocks = top.shape
    levels = np.maximum(np.concatenate([top, np.full((size, 1), table_y)], 1), table_y)
    near = _bits(np.abs(top[:, None, :] - levels[:, :, None]) <= s / 4)  # (B, N + 1)
    which = np.where(highest >= 0, highest, blocks).reshape(size, -1)  # (B, X*Z)
    height = np.take_along_axis(levels, which, 1).reshape(highest.shape)  # (B, X, Z): h(x, z)
    rests = held & np.take_along_axis(near, which, 1).reshape(highest.shape)  # (B, X, Z)
    stable = (height <= table_y) | (rests != 0)  # (B, X, Z)
    on_board = (np.abs(cx) <= limit)[:, :, None] & (np.abs(cz) <= limit)[:, None, :]
    gap = (
        (cx[:, :, None] - target[:, 0, None, None]) ** 2
        + (height - target[:, 1, None, None]) ** 2
        + (cz[:, None, :] - target[:, 2, None, None]) ** 2
    )  # (B, X, Z): squared distance to the target
    distance = np.where(stable & on_board, np.sqrt(gap), np.inf)  # (B, X, Z)

    xs = np.broadcast_to(cx[:, :, None], distance.shape).reshape(size, -1)  # (B, X*Z)
    zs = np.broadcast_to(cz[:, None, :], distance.shape).reshape(size, -1)
    ys = height.reshape(size, -1)
    flat = distance.reshape(size, -1)
    nearest = flat.min(-1, keepdims=True)  # (B, 1)
    tied = flat <= nearest + TIE_METRES  # (B, X*Z): among the nearest
    for key in (ys, xs, zs):  # among them the lowest y, then the smallest x, then z
        tied &= key == np.where(tied, key, np.inf).min(-1, keepdims=True)
    order = tied.argmax(-1)  # (B,)
    rows = np.arange(size)
    placed = np.stack([xs[rows, order], ys[rows, order], zs[rows, order]], axis=-1)  # (B, 3)
    found = np.isfinite(flat[rows, order]) & np.isfinite(target).all(-1)
    return np.where(found[:, None], placed, np.nan)


def _bits(flags: np.ndarray) -> np.ndarray:
    """(..., N) bool -> (...) uint64, bit n set where flags[..., n] (N < 53)."""
    return (flags * (np.uint64(1) << np.arange(flags.shape[-1], dtype=np.uint64))).sum(-1)


def occupiable(
    world: np.ndarray,
    block_mask: np.ndarray,
    pose: np.ndarray,
    table_y: float = TABLE_Y,
    *,
    block_length: float = BLOCK_LENGTH,
) -> np.ndarray:
    """Whether a block could be at each pose, to within a quarter block: (B,) bool.

    world (B, N, 3) metres, block_mask (B, N) (the moved block left out, `without_source`),
    pose (B, 3) metres. The pose's height is within a quarter block of the top of the highest
    block standing under its footprint (a block whose centre lies within half a block of the
    pose's in x and z, and no more than a quarter block above it), or of the table when none
    does; and no block at its level (centres less than half a block apart in height) overlaps it
    by more than a quarter block in both x and z.
    """
    s = block_length
    world = np.asarray(world, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    blocks = np.where(np.asarray(block_mask, dtype=bool)[..., None], world, np.nan)  # (B, N, 3)
    gap = np.abs(blocks - pose[:, None, :])  # (B, N, 3)
    dx, dy, dz = gap[..., 0], gap[..., 1], gap[..., 2]  # (B, N) each
    below = (dx < s / 2) & (dz < s / 2) & (blocks[..., 1] < pose[:, 1, None] + s / 4)  # (B, N)
    support = np.maximum(np.where(below, blocks[..., 1] + s, -np.inf).max(-1), table_y)  # (B,)
    level = np.abs(pose[:, 1] - support) <= s / 4
    clash = ((dx < 0.75 * s) & (dz < 0.75 * s) & (dy < s / 2)).any(-1)
    return level & ~clash & np.isfinite(pose).all(-1)
