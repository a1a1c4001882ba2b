"""The labeled half of the Bisk et al. release: digit and logo blocks, and the model reading them."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from toys import tiny_config

from blockmover.config import TrainData, load_config
from blockmover.data import (
    LOGOS,
    PAD,
    Vocab,
    block_labels,
    collate,
    load_split,
    make_batch,
    read_scenes,
    selection_splits,
    vocabulary_texts,
)
from blockmover.download import data_file
from blockmover.losses import Criterion, annealing_schedule
from blockmover.model import build_model
from blockmover.optim import Adam


@pytest.mark.parametrize(
    ("split", "instructions", "scenes"),
    [("train", 11871, 70), ("dev", 1719, 10), ("test", 3177, 20)],
)
def test_labeled_splits_hold_the_single_block_moves(data_dir, split, instructions, scenes):
    examples = load_split(split, data_dir, "labeled")
    assert len(examples) == instructions
    assert len({ex.scene for ex in examples}) == scenes
    assert all(ex.labels is not None and len(ex.labels) == len(ex.world) for ex in examples)
    assert all(8 <= len(ex.world) <= 20 for ex in examples)


def test_a1_and_a2_moves_are_left_out(data_dir):
    """An example per instruction of each A0 move, none of the multi-block moves."""
    scenes = read_scenes(data_file("devset.json.gz", data_dir))
    a0 = sum(len(m["notes"]) for s in scenes for m in s["notes"] if m["type"] == "A0")
    others = sum(len(m["notes"]) for s in scenes for m in s["notes"] if m["type"] != "A0")
    assert others > 0
    assert len(load_split("dev", data_dir, "labeled")) == a0


def _first_named(text: str, labels: tuple[str, ...]) -> int | None:
    """The block whose label a sentence names first (digits as numbers, logos by first word)."""
    found = []
    for block, label in enumerate(labels):
        word = re.escape(label.split()[0])
        found += [
            (m.start(), block) for m in re.finditer(rf"(?<![\w]){word}(?![\w])", text.lower())
        ]
    return min(found)[1] if found else None


def test_block_i_carries_the_ith_label_in_small_worlds_too(data_dir):
    """The rule `block_labels` implements, checked against the sentences: the first label a
    sentence names is the moved block in most sentences, in worlds of 20 blocks and of fewer."""
    examples = load_split("dev", data_dir, "labeled") + load_split("test", data_dir, "labeled")
    for small in (True, False):
        chosen = [ex for ex in examples if (len(ex.world) < 20) == small]
        assert chosen
        hits = np.mean([_first_named(ex.instruction, ex.labels) == ex.source for ex in chosen])
        assert hits > 0.9, (small, hits)


def test_block_labels():
    assert block_labels("digit", 3) == ("1", "2", "3")
    assert block_labels("logo", 20) == LOGOS
    assert block_labels("logo", 2) == ("adidas", "bmw")
    assert block_labels(None, 10) is None


def test_label_ids_and_tensor():
    vocab = Vocab.build(["move burger king left of 7", "heineken"])
    ids = vocab.label_ids(("burger king", "7", "esso"))  # esso: not in the vocabulary
    assert ids == [[vocab.index["burger"], vocab.index["king"]], [vocab.index["7"]], []]
    worlds = [np.zeros((3, 3)), np.zeros((2, 3))]
    batch = collate(worlds, [[2], [3, 4]], labels=[ids, None])
    assert batch.labels is not None
    assert batch.labels.shape == (2, 3, 2)
    assert batch.labels[0, 0].tolist() == ids[0]
    assert batch.labels[0, 2].tolist() == [PAD, PAD]
    assert (batch.labels[1] == PAD).all()  # a blank world's blocks carry nothing
    assert collate(worlds, [[2], [3]], labels=[None, None]).labels is None


def test_a_batch_is_cut_to_its_largest_world():
    worlds = [np.zeros((5, 3)), np.zeros((2, 3)), np.zeros((3, 3))]
    batch = collate(worlds, [[2], [3], [4]], labels=[[[2]] * 5, [[3]] * 2, [[4]] * 3])
    sub = batch.index(torch.tensor([1, 2]))
    assert sub.world.shape == (2, 3, 3)
    assert sub.block_mask.tolist() == [[True, True, False], [True, True, True]]
    assert sub.labels is not None and sub.labels.shape == (2, 3, 1)


def _labeled_world(rng: np.random.Generator, blocks: int = 6) -> np.ndarray:
    x = rng.permutation(np.linspace(-0.7, 0.7, blocks))
    return np.c_[x, np.full(blocks, 0.1), rng.uniform(-0.7, 0.7, blocks)]


def test_blank_blocks_read_as_the_papers_in_a_labeled_model():
    """A model with block labels gives a world of blank blocks (all PAD) exactly what it gives
    with no labels at all."""
    cfg = tiny_config("best", ["model.block_labels=true"])
    vocab = Vocab.build(["move the left block to the right", "1 2 3"])
    rng = np.random.default_rng(0)
    worlds = [_labeled_world(rng) for _ in range(3)]
    texts = [vocab.encode("move the left block to the right")] * 3
    model = build_model(cfg.model, len(vocab)).eval()
    plain = collate(worlds, texts)
    padded = collate(worlds, texts, labels=[[[]] * 6] * 3)
    assert padded.labels is not None
    a = model(plain.words, plain.lengths, plain.world, plain.block_mask)
    b = model(padded.words, padded.lengths, padded.world, padded.block_mask, padded.labels)
    assert torch.equal(a.source_logits, b.source_logits)
    assert torch.equal(a.expected_target, b.expected_target)


def test_a_labeled_model_learns_to_pick_the_named_block():
    """Worlds where only the label tells the source (block positions are random): a tiny model
    with block labels learns it; the same model without them stays near chance."""
    rng = np.random.default_rng(0)
    digits = [str(i + 1) for i in range(6)]
    worlds, texts, sources, labels = [], [], [], []
    for _ in range(96):
        source = int(rng.integers(6))
        worlds.append(_labeled_world(rng))
        texts.append(f"move block {digits[source]} to the left")
        sources.append(source)
        labels.append(tuple(digits))
    vocab = Vocab.build(texts + digits)
    targets = [w[s] for w, s in zip(worlds, sources, strict=True)]
    batch = collate(
        worlds, [vocab.encode(t) for t in texts], sources, targets,
        [vocab.label_ids(lab) for lab in labels],
    )  # fmt: skip
    accuracy = {}
    for with_labels in (True, False):
        torch.manual_seed(0)
        cfg = tiny_config("full", [f"model.block_labels={str(with_labels).lower()}"])
        model = build_model(cfg.model, len(vocab))
        criterion = Criterion(cfg.loss, model.sentence_dim)
        optimizer = Adam(list(model.parameters()) + list(criterion.parameters()), 3e-2, 0.0)
        stage = annealing_schedule(cfg.loss, 1)[0]
        for _ in range(60):
            out = model(batch.words, batch.lengths, batch.world, batch.block_mask, batch.labels)
            loss = criterion(out, batch.source, batch.target / 0.1524, stage, None, None)["total"]
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        model.eval()
        out = model(batch.words, batch.lengths, batch.world, batch.block_mask, batch.labels)
        accuracy[with_labels] = (out.source_logits.argmax(-1) == batch.source).float().mean()
    assert accuracy[True] > 0.95
    assert accuracy[False] < 0.5


def test_train_data_both_mixes_the_halves_and_selects_on_blank(data_dir):
    cfg = load_config("full", ["train.data=both"])
    assert cfg.train.data == TrainData.BOTH
    train, selection = selection_splits(cfg, data_dir)
    assert len(train) == 2493 + 11871
    assert len(selection) == 360 and all(ex.labels is None for ex in selection)
    folded = load_config("full", ["train.data=both", "train.folds=4", "train.fold=1"])
    train, held = selection_splits(folded, data_dir)
    assert all(ex.labels is None for ex in held)
    assert sum(ex.labels is not None for ex in train) == 11871
    labeled = load_config("full", ["train.data=labeled"])
    train, selection = selection_splits(labeled, data_dir)
    assert len(train) == 11871 and len(selection) == 1719


def test_vocabulary_holds_every_label(data_dir):
    examples = load_split("dev", data_dir, "labeled")
    vocab = Vocab.build(vocabulary_texts(examples))
    batch = make_batch(examples, vocab)
    assert batch.labels is not None
    named = batch.labels[..., 0] != PAD  # (B, N): the first token of every real block's label
    assert torch.equal(named, batch.block_mask)
