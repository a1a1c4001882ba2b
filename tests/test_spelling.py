"""Which words spell a block's label (`model.label_spelling`), and the model reading them."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from toys import tiny_config

from blockmover.config import LabelSpelling
from blockmover.data import LOGOS, Vocab, collate, load_split, make_batch, tokenize
from blockmover.model import build_model
from blockmover.spelling import SPELLINGS, edits, is_typo, loose_positions

DIGITS = tuple(str(i + 1) for i in range(20))


def _named(text: str, labels: tuple[str, ...]) -> dict[str, list[str]]:
    """label -> the words of `text` that spell it (loose)."""
    tokens = tokenize(text)
    found = loose_positions(tokens, [tokenize(label) for label in labels])
    return {label: [tokens[t] for t in at] for label, at in zip(labels, found, strict=True) if at}


def test_edits_count_swaps_as_one():
    assert edits("heineken", "heineken") == 0
    assert edits("heinekin", "heineken") == 1
    assert edits("tiwtter", "twitter") == 1  # a swap of neighbours
    assert edits("macdonald", "mcdonalds") == 2


@pytest.mark.parametrize(
    ("word", "token", "spells"),
    [
        ("heinikin", "heineken", True),  # two edits in a long word
        ("mercedez", "mercedes", True),
        ("starbuck", "starbucks", True),
        ("nvida", "nvidia", True),
        ("kind", "king", False),  # too short to be a typo
        ("shall", "shell", False),  # an English word
        ("pepsi", "pepsi", False),  # the word itself is no typo
        ("xeineken", "heineken", False),  # another first letter
        ("hein", "heineken", False),
    ],
)
def test_typos(word, token, spells):
    assert is_typo(word, token) is spells


def test_logos_spelled_loosely():
    named = _named("Move the McDonald's tile below Heinekin, next to the coke", LOGOS)
    assert named == {"heineken": ["heinekin"], "mcdonalds": ["mcdonald"], "coca cola": ["coke"]}


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("move block seven one space left of block 3", {"3": ["3"], "7": ["seven"]}),
        ("the six box goes above the 20", {"6": ["six"], "20": ["20"]}),
        ("move block 15 one space to the right", {"15": ["15"]}),  # a count, not block 1
        ("place 4 between the two blocks", {"4": ["4"]}),
        ("the one with the shell", {}),
        ("take block number fourteen", {"14": ["fourteen"]}),
    ],
)
def test_number_words_name_a_block_only_where_they_read_as_a_name(text, named):
    assert _named(text, DIGITS) == named


def test_a_users_labels_are_spelled_loosely_too():
    assert _named("put fedexx left of the ups", ("fedex", "ups", "dhl")) == {
        "fedex": ["fedexx"],
        "ups": ["ups"],
    }


def test_exact_spelling_is_the_models_id_match(data_dir):
    """On labeled dev, the exact positions are what the model's own id match finds, so a run
    of `exact` spelling (all runs before the choice existed) reads labels as it did."""
    examples = load_split("dev", data_dir, dataset="labeled")[:300]
    vocab = Vocab.build([ex.instruction for ex in examples] + list(LOGOS) + list(DIGITS))
    batch = make_batch(examples, vocab)
    assert batch.spelled is None and batch.labels is not None
    by_ids = ((batch.words[:, None, None, :] == batch.labels[..., None]) & (batch.labels != 0)[..., None]).any(2)  # fmt: skip
    for row, ex in enumerate(examples):
        tokens = vocab.tokens(ex.instruction)
        found = SPELLINGS[LabelSpelling.EXACT](tokens, [tokenize(label) for label in ex.labels])
        for block, positions in enumerate(found):
            assert by_ids[row, block].nonzero().flatten().tolist() == positions


@pytest.mark.parametrize("spelling", list(LabelSpelling))
def test_every_spelling_reads_a_labeled_batch(spelling):
    """Each spelling gives a batch the model runs on; loose marks 'heinekin' for Heineken and
    keeps the marks through a sub-batch's cut."""
    texts = ["move heinekin left of bmw", "put adidas on bmw"]
    vocab = Vocab.build([*texts, *LOGOS[:3], "heineken"], spelling=spelling)
    rng = np.random.default_rng(0)
    worlds = [np.c_[rng.uniform(-0.5, 0.5, 6), np.full(6, 0.1), rng.uniform(-0.5, 0.5, 6)]] * 2
    labels = [LOGOS[:6], LOGOS[:3]]
    tokens = [vocab.tokens(t) for t in texts]
    batch = collate(
        [worlds[0], worlds[1][:3]],
        [vocab.ids(words) for words in tokens],
        labels=[vocab.label_ids(given) for given in labels],
        spelled=[vocab.spelled(words, given) for words, given in zip(tokens, labels, strict=True)],
    )
    if spelling == LabelSpelling.EXACT:
        assert batch.spelled is None
    else:
        assert batch.spelled is not None and batch.spelled.shape == (2, 6, 5)
        assert batch.spelled[0, 5].tolist() == [False, True, False, False, False]  # heinekin
        sub = batch.index(torch.tensor([1]))
        assert sub.spelled is not None and sub.spelled.shape == (1, 3, 4)
        assert sub.spelled[0, 0].tolist() == [False, True, False, False]  # adidas
    cfg = tiny_config("best", ["model.block_labels=true", f"model.label_spelling={spelling}"])
    model = build_model(cfg.model, len(vocab)).eval()
    out = model(
        batch.words, batch.lengths, batch.world, batch.block_mask, batch.labels,
        spelled=batch.spelled,
    )  # fmt: skip
    assert (
        out.source_logits is not None and torch.isfinite(out.source_logits[batch.block_mask]).all()
    )


def test_the_spelled_mask_is_what_the_label_encoder_reads():
    """Handing the model the mask its id match would find changes nothing, bit for bit; a mask
    that marks another block changes the source scores."""
    texts = ["move heineken left of bmw"]
    vocab = Vocab.build([*texts, *LOGOS[:4]])
    rng = np.random.default_rng(1)
    world = np.c_[rng.uniform(-0.5, 0.5, 4), np.full(4, 0.1), rng.uniform(-0.5, 0.5, 4)]
    labels = LOGOS[:4]
    batch = collate([world], [vocab.encode(texts[0])], labels=[vocab.label_ids(labels)])
    torch.manual_seed(0)
    model = build_model(tiny_config("best", ["model.block_labels=true"]).model, len(vocab)).eval()
    assert batch.labels is not None
    by_ids = model(batch.words, batch.lengths, batch.world, batch.block_mask, batch.labels)
    mask = torch.zeros(1, 4, 5, dtype=torch.bool)
    mask[0, 1, 4] = True  # bmw
    given = model(
        batch.words, batch.lengths, batch.world, batch.block_mask, batch.labels, spelled=mask
    )
    assert torch.equal(by_ids.source_logits, given.source_logits)
    mask[0, 1, 4], mask[0, 0, 4] = False, True  # "bmw" now spells adidas
    moved = model(
        batch.words, batch.lengths, batch.world, batch.block_mask, batch.labels, spelled=mask
    )
    assert not torch.equal(by_ids.source_logits, moved.source_logits)
