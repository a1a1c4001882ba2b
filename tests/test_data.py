"""The loader against the facts in docs/design.md, on the real files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from blockmover.data import (
    PAD,
    UNK,
    Vocab,
    collate,
    load_split,
    make_batch,
    read_scenes,
    scene_examples,
    tokenize,
)
from blockmover.download import data_file


@pytest.mark.parametrize(
    ("split", "count", "scenes"), [("train", 2493, 28), ("dev", 360, 4), ("test", 720, 8)]
)
def test_split_sizes(data_dir, split, count, scenes):
    examples = load_split(split, data_dir)
    assert len(examples) == count
    assert len({ex.scene for ex in examples}) == scenes
    assert len({ex.key for ex in examples}) == count  # (scene, start, note) is an identity


def test_scene_names_unique_across_splits(data_dir):
    names = [ex.scene for split in ("train", "dev", "test") for ex in load_split(split, data_dir)]
    by_split = [{ex.scene for ex in load_split(s, data_dir)} for s in ("train", "dev", "test")]
    assert len(set(names)) == sum(len(s) for s in by_split)


def test_source_and_target_facts(data_dir):
    scenes = {s["filename"]: s for s in read_scenes(data_file("trainset_blank.json.gz", data_dir))}
    assert {n for n, s in scenes.items() if len(s["states"]) == 10} == {
        "final_13",
        "final_21",
        "final_22",
    }
    for scene in scenes.values():
        states = np.asarray(scene["states"])
        for ex in scene_examples(scene):
            after = states[ex.start + 1]
            moved = np.linalg.norm(after - states[ex.start], axis=1)
            assert ex.source == int(np.argmax(moved))
            np.testing.assert_allclose(ex.target, after[ex.source])
            np.testing.assert_allclose(ex.world, states[ex.start])


def test_move_where_two_blocks_change(data_dir):
    scene = next(
        s
        for s in read_scenes(data_file("trainset_blank.json.gz", data_dir))
        if s["filename"] == "final_13"
    )
    states = np.asarray(scene["states"])
    moved = np.linalg.norm(states[3] - states[2], axis=1)
    changed = np.flatnonzero(moved > 1e-6)
    assert len(changed) == 2  # the source, and a floating block that drops one level
    ex = next(e for e in scene_examples(scene) if e.start == 2)
    dropped = [i for i in changed if i != ex.source][0]
    np.testing.assert_allclose(moved[dropped], 0.1524, atol=1e-4)
    assert moved[ex.source] > moved[dropped]


def test_vocab_is_train_only_with_unknown_word(data_dir):
    train = load_split("train", data_dir)
    vocab = Vocab.build([ex.instruction for ex in train])
    assert vocab.words[PAD] == "<pad>" and vocab.words[UNK] == "<unk>"
    assert vocab.encode("move the zzyzx block") == [
        vocab.index["move"],
        vocab.index["the"],
        UNK,
        vocab.index["block"],
    ]
    assert vocab.unknown("move the zzyzx block") == ["zzyzx"]
    batch = make_batch(load_split("test", data_dir), vocab)
    assert batch.words.shape[0] == 720 and (batch.lengths > 0).all()
    assert ((batch.words != PAD).sum(1) == batch.lengths).all()


def test_tokenize():
    assert tokenize("Move it 2 blocks-left, please.") == [
        "move",
        "it",
        "2",
        "blocks",
        "-",
        "left",
        ",",
        "please",
        ".",
    ]


def test_collate_pads_ragged_worlds_and_instructions():
    """Padding words and blocks, with each row's values where they were (collate builds the
    batch in whole-array steps)."""
    worlds = [np.full((3, 3), 0.1), np.arange(15.0).reshape(5, 3) / 7, [[0.3, 0.0762, -0.2]]]
    batch = collate(
        worlds, [[4, 5], [6], [7, 8, 9]], [2, 4, 0], [np.ones(3), np.zeros(3), -np.ones(3)]
    )
    assert batch.words.tolist() == [[4, 5, PAD], [6, PAD, PAD], [7, 8, 9]]
    assert batch.lengths.tolist() == [2, 1, 3]
    assert batch.block_mask.tolist() == [[True] * 3 + [False] * 2, [True] * 5, [True] + [False] * 4]
    assert batch.world.dtype == torch.float32 and batch.world.shape == (3, 5, 3)
    for row, world in enumerate(worlds):
        expected = torch.as_tensor(np.asarray(world), dtype=torch.float32)
        assert torch.equal(batch.world[row, : len(world)], expected)
        assert not batch.world[row, len(world) :].any()
    assert batch.source.tolist() == [2, 4, 0]
    assert batch.target[2].tolist() == [-1.0, -1.0, -1.0]
