"""The templated sentences' two levers: a share drawn each epoch (`data.epoch_rows`, with the
labeled draw) and the weight of their target terms (`train.synthetic_target_weight`)."""

from __future__ import annotations

import pytest
import torch
from toys import tiny_config, toy_batch, toy_epoch

from blockmover.config import load_config
from blockmover.data import LABELED_KEY, PAD, Batch, epoch_rows
from blockmover.errors import ConfigError
from blockmover.losses import Criterion


def _batch(rows: int, labeled: int = 0) -> Batch:
    """`rows` one-block examples, the last `labeled` of them labeled (labels=None if none)."""
    labels = None
    if labeled:
        labels = torch.full((rows, 1, 1), PAD)
        labels[rows - labeled :] = 7
    return Batch(
        words=torch.ones(rows, 3, dtype=torch.long),
        lengths=torch.arange(rows) % 3 + 1,
        world=torch.zeros(rows, 1, 3),
        block_mask=torch.ones(rows, 1, dtype=torch.bool),
        source=torch.zeros(rows, dtype=torch.long),
        target=torch.zeros(rows, 3),
        labels=labels,
    )


def test_a_share_of_one_draws_nothing_and_keeps_every_row():
    data = _batch(10)
    templated = torch.arange(10) >= 4
    generator = torch.Generator().manual_seed(0)
    before = generator.get_state()
    rows, keys = epoch_rows(data, 0, generator, templated, 1.0)
    assert rows is None and torch.equal(keys, data.lengths)
    assert torch.equal(generator.get_state(), before)  # the paper's random stream is untouched


@pytest.mark.parametrize("share, kept", [(0.5, 3), (0.0, 0), (2 / 3, 4)])
def test_a_share_of_the_templated_rows_is_drawn_and_every_other_row_kept(share, kept):
    data = _batch(10)
    templated = torch.arange(10) >= 4  # rows 4-9 templated
    rows, keys = epoch_rows(data, 0, torch.Generator().manual_seed(0), templated, share)
    assert rows is not None
    assert torch.equal(rows[rows < 4], torch.arange(4))  # every crowd row, once
    assert int((rows >= 4).sum()) == kept and len(set(rows.tolist())) == len(rows)
    assert torch.equal(keys, data.lengths[rows])


def test_the_templated_draw_is_fresh_each_epoch():
    data = _batch(40)
    templated = torch.arange(40) >= 10
    generator = torch.Generator().manual_seed(0)
    first, _ = epoch_rows(data, 0, generator, templated, 0.5)
    second, _ = epoch_rows(data, 0, generator, templated, 0.5)
    assert first is not None and second is not None
    assert not torch.equal(first, second)


def test_labeled_and_templated_draws_compose():
    data = _batch(20, labeled=8)  # rows 0-11 blank (4-11 templated), 12-19 labeled
    templated = (torch.arange(20) >= 4) & (torch.arange(20) < 12)
    rows, keys = epoch_rows(data, 5, torch.Generator().manual_seed(1), templated, 0.25)
    assert rows is not None
    assert torch.equal(rows[rows < 4], torch.arange(4))
    assert int(((rows >= 4) & (rows < 12)).sum()) == 2  # a quarter of the 8 templated rows
    assert int((rows >= 12).sum()) == 5  # labeled_per_epoch
    assert torch.equal(keys, data.lengths[rows] + (rows >= 12) * LABELED_KEY)
    assert torch.equal(rows, rows.sort().values)


def test_a_synthetic_share_outside_zero_to_one_is_refused():
    with pytest.raises(ConfigError, match="synthetic_share"):
        load_config("best", ["train.synthetic_share=1.5"])
    assert load_config("best").train.synthetic_share == 1.0


@pytest.mark.parametrize("weight", [1.0, 0.25])
def test_the_training_step_weights_only_the_templated_rows_targets(weight):
    given = []

    class Spy(Criterion):
        def forward(self, *args, **kwargs):
            given.append(args[6] if len(args) > 6 else kwargs.get("target_weight"))
            return super().forward(*args, **kwargs)

    vocab, batch = toy_batch(8)
    templated = torch.arange(8) >= 3  # rows 3-7 templated
    cfg = tiny_config("full", [f"train.synthetic_target_weight={weight}", "train.batch_size=8"])
    toy_epoch(cfg, vocab, batch, Spy, templated=templated)
    assert len(given) == 1
    if weight == 1.0:
        assert given[0] is None  # no weights: the unweighted means, bit for bit
    else:
        # one batch of all 8 rows, in the bucketed order: each row's weight by its kind
        assert sorted(given[0].tolist()) == [weight] * 5 + [1.0] * 3
