"""Block features on a hand-made world."""

from __future__ import annotations

import math

import torch

from blockmover.features import block_features

L = 0.1524


def test_features_of_a_hand_made_world():
    world = torch.tensor(
        [[[0.0, 0.0762, 0.0], [0.0, 0.0762 + L, 0.0], [0.5, 0.0762, -0.5], [9, 9, 9]]]
    )
    mask = torch.tensor([[True, True, True, False]])
    f = block_features(world, mask, "all", board_half_extent=1.0)
    assert f.shape == (1, 4, 12)
    torch.testing.assert_close(f[0, :3, :3], world[0, :3])
    # Corners (-1,-1), (-1,1), (1,-1), (1,1) in (x, z).
    torch.testing.assert_close(f[0, 0, 3:7], torch.full((4,), math.sqrt(2.0)))
    torch.testing.assert_close(
        f[0, 2, 3:7],
        torch.tensor(
            [math.hypot(1.5, 0.5), math.hypot(1.5, 1.5), math.hypot(0.5, 0.5), math.hypot(0.5, 1.5)]
        ),
    )
    # Edges: right (x=1), top (z=1), left (x=-1), bottom (z=-1).
    torch.testing.assert_close(f[0, 2, 7:11], torch.tensor([0.5, 1.5, 1.5, 0.5]))
    assert f[0, :3, 11].tolist() == [1.0, 1.0, 0.0]  # the two stacked blocks, not the lone one
    assert (f[0, 3] == 0).all()  # padding


def test_padding_block_never_makes_a_stack():
    world = torch.tensor([[[0.3, 0.0762, 0.3], [0.0, 0.0, 0.0]]])
    f = block_features(world, torch.tensor([[True, False]]), "all")
    assert f[0, 0, 11] == 0


def test_position_only():
    world = torch.rand(2, 5, 3)
    assert block_features(world, torch.ones(2, 5, dtype=torch.bool), "position").shape == (2, 5, 3)
