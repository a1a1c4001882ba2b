"""Placement (`blockmover.placement`): crafted worlds (a stack, gaps between blocks, the board's
edge, a target inside a block, ties), its optimality against a brute-force search, and, on dev
and test, that every placed target can be occupied.

`can_occupy` and `placeable` below are independent implementations of the rules, written per
example in plain Python: they share no code with the module under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from blockmover.constants import BLOCK_LENGTH as S
from blockmover.constants import BOARD_HALF_EXTENT, TABLE_Y
from blockmover.placement import INSIDE, MAX_PLACED_BLOCKS, occupiable, place, without_source

Y0 = TABLE_Y
LIMIT = BOARD_HALF_EXTENT - S / 2  # the farthest a placed block's centre may be from the centre


def can_occupy(blocks: list, pose: list, table_y: float = Y0) -> bool:
    """The issue's rule: the height within a quarter block of the top of what stands under the
    footprint (blocks whose centre is within half a block in x and z, not more than a quarter
    block above), or of the table; and no block at its level (heights less than half a block
    apart) overlapping it by more than a quarter block in both x and z."""
    x, y, z = pose
    support = table_y
    for bx, by, bz in blocks:
        if abs(bx - x) < S / 2 and abs(bz - z) < S / 2 and by < y + S / 4:
            support = max(support, by + S)
    if abs(y - support) > S / 4:
        return False
    for bx, by, bz in blocks:
        if abs(by - y) < S / 2 and S - abs(bx - x) > S / 4 and S - abs(bz - z) > S / 4:
            return False
    return True


def placeable(blocks: list, pose: list, table_y: float = Y0, slack: float = 1e-9) -> bool:
    """The placement rule, strictly: the pose is the top of its column (the highest block whose
    square shares area with its own, or the table), its centre lies over the top face of a
    block it rests on (unless on the table), and the whole block is on the board."""
    x, y, z = pose
    if abs(x) > LIMIT + slack or abs(z) > LIMIT + slack:
        return False
    overlapping = [b for b in blocks if abs(b[0] - x) < S and abs(b[2] - z) < S]
    top = max([table_y] + [b[1] + S for b in overlapping])
    if abs(y - top) > slack:
        return False
    if y <= table_y + slack:
        return True
    return any(
        abs(b[0] - x) <= S / 2 and abs(b[2] - z) <= S / 2 and abs(b[1] + S - y) <= S / 4
        for b in overlapping
    )


def place_one(blocks: list, target: list, table_y: float = Y0) -> np.ndarray:
    world = np.array(blocks, dtype=float).reshape(1, -1, 3)
    mask = np.ones(world.shape[:2], dtype=bool)
    return place(world, mask, np.array([target], dtype=float), table_y)[0]


# ---------------------------------------------------------------- crafted worlds


def test_target_above_a_stack_lands_on_its_top() -> None:
    blocks = [[0.0, Y0, 0.0], [0.0, Y0 + S, 0.0], [0.5, Y0, 0.5]]
    placed = place_one(blocks, [0.01, 0.33, 0.02])
    assert placed == pytest.approx([0.01, Y0 + 2 * S, 0.02], abs=1e-12)


def test_target_in_mid_air_next_to_a_stack_comes_down_to_the_table() -> None:
    blocks = [[0.0, Y0, 0.0], [0.0, Y0 + S, 0.0]]
    placed = place_one(blocks, [0.3, Y0 + S, 0.0])
    assert placed == pytest.approx([0.3, Y0, 0.0], abs=1e-12)


def test_target_inside_a_block_moves_beside_it() -> None:
    # 2 cm inside the block from its centre: beside it (0.13 m away) beats on top (0.15 m).
    placed = place_one([[0.0, Y0, 0.0]], [0.02, Y0, 0.0])
    assert placed == pytest.approx([S + INSIDE, Y0, 0.0], abs=1e-12)


def test_target_over_the_edge_of_a_block_rests_with_its_centre_on_the_block() -> None:
    # The centre is kept over the top face (it would topple otherwise): x = s/2, not 0.1.
    placed = place_one([[0.0, Y0, 0.0]], [0.1, Y0 + S, 0.0])
    assert placed == pytest.approx([S / 2 - INSIDE, Y0 + S, 0.0], abs=1e-12)


def test_a_gap_a_block_fits_in() -> None:
    # Centres 0.32 m apart leave a 1.5 cm wide strip of x where a block fits between them.
    blocks = [[-0.16, Y0, 0.0], [0.16, Y0, 0.0]]
    placed = place_one(blocks, [0.05, Y0, 0.0])
    assert placed == pytest.approx([0.16 - S - INSIDE, Y0, 0.0], abs=1e-12)
    assert placeable(blocks, list(placed))


def test_a_gap_too_narrow_sends_the_block_out_of_it() -> None:
    # 0.28 m apart: no block fits between. The nearest poses are on the table just in front of
    # and behind the pair (0.1524 m); on top of either block is 0.165 m. Of the two ties in
    # front and behind, the smaller z wins.
    blocks = [[-0.14, Y0, 0.0], [0.14, Y0, 0.0]]
    placed = place_one(blocks, [0.0, Y0, 0.0])
    assert placed == pytest.approx([0.0, Y0, -S - INSIDE], abs=1e-12)


def test_ties_go_to_the_smallest_x() -> None:
    # Just below a block's centre: the four poses beside it are equally near (on top is
    # farther); the tie goes to the lowest, then the smallest x.
    placed = place_one([[0.0, Y0, 0.0]], [0.0, Y0 - 0.01, 0.0])
    assert placed == pytest.approx([-S - INSIDE, Y0, 0.0], abs=1e-12)


def test_the_answer_does_not_depend_on_the_order_of_the_blocks() -> None:
    blocks = [[0.0, Y0, 0.0], [0.3, Y0, 0.1], [-0.3, Y0, 0.2], [0.3, Y0 + S, 0.1]]
    target = [0.15, 0.2, 0.1]
    first = place_one(blocks, target)
    for order in ([3, 2, 1, 0], [1, 3, 0, 2]):
        assert place_one([blocks[i] for i in order], target) == pytest.approx(first, abs=0)


def test_the_board_edge_keeps_the_whole_block_on_the_board() -> None:
    placed = place_one([[0.0, Y0, 0.0]], [1.4, 0.5, -2.0])
    assert placed == pytest.approx([LIMIT, Y0, -LIMIT], abs=1e-12)
    # A block at the edge: the pose beside it on the board's side, not past the edge.
    edge = [[LIMIT, Y0, 0.0]]
    placed = place_one(edge, [LIMIT + 0.01, Y0, 0.0])
    assert placed[0] <= LIMIT
    assert placeable(edge, list(placed))


def test_the_source_leaves_its_place() -> None:
    # The target is where the source itself stands: without it, that place is free.
    world = np.array([[[0.0, Y0, 0.0], [0.4, Y0, 0.0]]])
    mask = without_source(np.ones((1, 2), dtype=bool), np.array([0]))
    assert mask.tolist() == [[False, True]]
    placed = place(world, mask, np.array([[0.0, Y0, 0.0]]))
    assert placed[0] == pytest.approx([0.0, Y0, 0.0], abs=0)


def test_table_height_is_a_parameter() -> None:
    # Labeled worlds stand their table blocks at y = 0.1.
    placed = place_one([[0.0, 0.1, 0.0]], [0.0, 0.4, 0.0], table_y=0.1)
    assert placed == pytest.approx([0.0, 0.1 + S, 0.0], abs=1e-12)
    placed = place_one([[0.0, 0.1, 0.0]], [0.5, 0.4, 0.0], table_y=0.1)
    assert placed == pytest.approx([0.5, 0.1, 0.0], abs=1e-12)


def test_padding_and_a_non_finite_target() -> None:
    world = np.zeros((2, 3, 3))
    world[:, 0] = [0.0, Y0, 0.0]
    mask = np.array([[True, False, False], [True, False, False]])  # padded slots at the origin
    targets = np.array([[0.3, Y0, 0.0], [math.nan, Y0, 0.0]])
    placed = place(world, mask, targets)
    assert placed[0] == pytest.approx([0.3, Y0, 0.0], abs=0)
    assert np.isnan(placed[1]).all()
    assert place(np.zeros((0, 3, 3)), np.zeros((0, 3), bool), np.zeros((0, 3))).shape == (0, 3)


# ---------------------------------------------------------------- optimality


def random_world(rng: np.random.Generator, n: int) -> list[list[float]]:
    """Blocks on a 0.16 m grid of the board, some stacked (towers of up to 3)."""
    cells = rng.choice(121, size=n, replace=False)
    blocks: list[list[float]] = []
    for k, cell in enumerate(cells):
        x, z = (cell % 11 - 5) * 0.16, (cell // 11 - 5) * 0.16
        if k % 3 == 2 and blocks:  # on top of an earlier block, a little off its centre
            bx, by, bz = blocks[rng.integers(len(blocks))]
            blocks.append([bx + rng.uniform(-0.03, 0.03), by + S, bz + rng.uniform(-0.03, 0.03)])
        else:
            blocks.append([x + rng.uniform(-0.02, 0.02), Y0, z + rng.uniform(-0.02, 0.02)])
    return blocks


def brute_force_nearest(blocks: list, target: list, step: float = 0.004) -> float:
    """The smallest distance from the target to a placeable pose, searched on a fine grid of
    the board and on each block's top face (plain numpy, per example)."""
    axis = np.arange(-LIMIT, LIMIT + 1e-12, step)
    xs, zs = np.meshgrid(axis, axis, indexing="ij")
    xs, zs = xs.ravel(), zs.ravel()
    tops = np.full(xs.shape, Y0)
    for bx, by, bz in blocks:
        over = (np.abs(xs - bx) < S) & (np.abs(zs - bz) < S)
        tops = np.where(over, np.maximum(tops, by + S), tops)
    ok = tops <= Y0
    for bx, by, bz in blocks:
        ok |= (
            (np.abs(xs - bx) <= S / 2)
            & (np.abs(zs - bz) <= S / 2)
            & (np.abs(by + S - tops) <= S / 4)
        )
    gap = np.sqrt((xs - target[0]) ** 2 + (tops - target[1]) ** 2 + (zs - target[2]) ** 2)
    return float(gap[ok].min())


def test_placement_is_nearest_against_a_brute_force_search() -> None:
    rng = np.random.default_rng(0)
    worlds = [random_world(rng, 10) for _ in range(12)]
    targets = []
    for blocks in worlds:  # near a block (often inside one or in mid-air), or anywhere
        bx, by, bz = blocks[rng.integers(len(blocks))]
        near = [bx + rng.normal(0, 0.1), by + rng.normal(0.1, 0.1), bz + rng.normal(0, 0.1)]
        targets.append(near)
    world = np.array(worlds)
    placed = place(world, np.ones(world.shape[:2], dtype=bool), np.array(targets))
    for blocks, target, pose in zip(worlds, targets, placed, strict=True):
        assert placeable(blocks, list(pose))
        assert can_occupy(blocks, list(pose))
        found = float(np.linalg.norm(pose - np.array(target)))
        # The grid search can only do worse (by up to its step); placement never does.
        assert found <= brute_force_nearest(blocks, target) + 1e-5


# ---------------------------------------------------------------- the data


@pytest.fixture(scope="module")
def shipped_predictions(data_dir):
    """Dev and test with the first member of the shipped weights, by each read-out (placement
    follows the read target, one member's or an ensemble's alike)."""
    from blockmover.data import load_split, make_batch
    from blockmover.evaluate import load_runs
    from blockmover.predict import READOUTS, predict

    members = load_runs([])[:1]
    found = {}
    for split in ("dev", "test"):
        examples = load_split(split, data_dir)
        batch = make_batch(examples, members[0].vocab)
        for readout in READOUTS:
            found[split, readout] = (examples, predict(members, batch, readout=readout))
    return found


@pytest.mark.parametrize("split", ["dev", "test"])
@pytest.mark.parametrize("readout", ["expectation", "most-probable"])
def test_every_placed_target_can_be_occupied(shipped_predictions, split, readout) -> None:
    examples, prediction = shipped_predictions[split, readout]
    refused = []
    for i, ex in enumerate(examples):
        blocks = [list(b) for j, b in enumerate(ex.world) if j != prediction.source[i]]
        pose = list(prediction.placed_target[i])
        if not (can_occupy(blocks, pose) and placeable(blocks, pose, slack=1e-6)):
            refused.append((ex.scene, ex.start, ex.note, pose))
    assert refused == []
    # The module's own looser check agrees.
    world = np.stack([ex.world for ex in examples])
    mask = without_source(np.ones(world.shape[:2], dtype=bool), prediction.source)
    assert occupiable(world, mask, prediction.placed_target).all()


@pytest.mark.parametrize("split", ["dev", "test"])
def test_gold_targets_can_be_occupied_and_are_placed_where_they_are(data_dir, split) -> None:
    from blockmover.data import load_split

    examples = load_split(split, data_dir)
    for ex in examples:
        blocks = [list(b) for j, b in enumerate(ex.world) if j != ex.source]
        assert can_occupy(blocks, list(ex.target)), (ex.scene, ex.start, ex.note)
    world = np.stack([ex.world for ex in examples])
    mask = without_source(
        np.ones(world.shape[:2], dtype=bool), np.array([e.source for e in examples])
    )
    gold = np.stack([ex.target for ex in examples])
    assert occupiable(world, mask, gold).all()
    assert np.abs(place(world, mask, gold) - gold).max() < 1e-12


def test_the_raw_targets_of_the_shipped_weights_often_cannot_be_occupied(
    shipped_predictions,
) -> None:
    # What placement is for: the shipped model's raw expectation targets on test are often in
    # mid-air or inside a block (54% can be occupied with the true source taken out; the paper's
    # full model about 40%), where every placed target can be.
    examples, prediction = shipped_predictions["test", "expectation"]
    ok = [
        can_occupy([list(b) for j, b in enumerate(ex.world) if j != ex.source], list(t))
        for ex, t in zip(examples, prediction.target.astype(float), strict=True)
    ]
    assert 0.3 < np.mean(ok) < 0.7


def test_a_world_of_the_most_blocks_placement_takes_and_one_more() -> None:
    """Sets of blocks are integers of bits: the 52nd block (the highest bit) still counts, and
    a 53rd is refused rather than read wrongly."""
    n = MAX_PLACED_BLOCKS
    # A row of blocks along z at x = 0, the last one (the highest top, so the highest bit) a
    # second level on the first.
    world = np.array([[[0.0, Y0, -0.8 + 0.031 * k] for k in range(n)]])
    world[0, -1] = [0.0, Y0 + S, -0.8]
    placed = place(world, np.ones((1, n), dtype=bool), np.array([[0.0, Y0 + 2 * S, -0.8]]))
    np.testing.assert_allclose(placed[0], [0.0, Y0 + 2 * S, -0.8], atol=1e-5)  # on the stack
    with pytest.raises(ValueError, match="at most"):
        place(np.zeros((1, n + 1, 3)), np.ones((1, n + 1), dtype=bool), np.zeros((1, 3)))
