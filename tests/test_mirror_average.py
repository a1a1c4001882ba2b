"""Reading a world both ways (`model.mirror_average`, beyond the paper): the world as given and
mirrored in x, the two readings averaged, the source where `SOURCE_BOTH_WAYS` says."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from toys import tiny_config, toy_batch

from blockmover.config import ConfigError, MirrorAverage, load_config
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import Batch, mirror_table
from blockmover.model import build_model
from blockmover.model.output import SOURCE_BOTH_WAYS, ModelOutput, forward
from blockmover.predict import TrainedModel, predict

# toy_batch's sentences: "move the left block to the right" names a side; "put the top block on
# the stack" and "take the block at the bottom and move it up" name none; "the rightmost block
# goes left" names two ("rightmost" mirrors to "leftmost", which the toy vocabulary lacks).
NAMES_A_SIDE = [True, False, False, True]


@pytest.fixture(scope="module")
def toy() -> tuple:
    cfg = tiny_config("best")
    vocab, batch = toy_batch(size=4, blocks=5, seed=1)
    torch.manual_seed(0)
    model = build_model(cfg.model, len(vocab))
    model.eval()
    return cfg, vocab, batch, model, torch.tensor(mirror_table(vocab.words))


def _mirrored(batch: Batch, ids: torch.Tensor) -> Batch:
    return batch.mirrored(torch.ones(len(batch), dtype=torch.bool), ids[batch.words])


def _back(target: torch.Tensor) -> torch.Tensor:
    return target * torch.tensor([-1.0, 1.0, 1.0])  # (B, 3): x negated back


@torch.no_grad()
def _readings(toy: tuple) -> tuple[ModelOutput, ModelOutput]:
    _, _, batch, model, ids = toy
    return forward(model, batch), forward(model, _mirrored(batch, ids))


@torch.no_grad()
def test_none_is_the_one_reading_bit_for_bit(toy: tuple) -> None:
    _, _, batch, model, ids = toy
    once, asked = forward(model, batch), forward(model, batch, ids, MirrorAverage.NONE)
    for field in dataclasses.fields(ModelOutput):
        a, b = getattr(once, field.name), getattr(asked, field.name)
        assert (a is None and b is None) or torch.equal(a, b), field.name


def test_every_choice_but_none_has_its_source_rows() -> None:
    assert set(SOURCE_BOTH_WAYS) == set(MirrorAverage) - {MirrorAverage.NONE}


@pytest.mark.parametrize("choice", list(SOURCE_BOTH_WAYS))
@torch.no_grad()
def test_each_choice_averages_the_target_and_the_source_of_its_rows(
    toy: tuple, choice: MirrorAverage
) -> None:
    _, _, batch, model, ids = toy
    once, mirrored = _readings(toy)
    both = forward(model, batch, ids, choice)
    # The target is the mean of the two readings' targets, the mirrored one read back.
    mean_target = (once.expected_target + _back(mirrored.expected_target)) / 2  # (B, 3)
    torch.testing.assert_close(both.expected_target, mean_target, atol=1e-5, rtol=1e-5)
    # The source is the mean of the two readings' probabilities in the rows the choice names,
    # the first reading's elsewhere; the blocks are the same blocks in both worlds.
    rows = SOURCE_BOTH_WAYS[choice](batch.words, ids[batch.words])  # (B,)
    expected_rows = [True] * 4 if choice == MirrorAverage.EVERY else NAMES_A_SIDE
    assert rows.tolist() == expected_rows
    mean_probs = (once.source_probs + mirrored.source_probs) / 2  # (B, N)
    expected = torch.where(rows[:, None], mean_probs, once.source_probs)
    torch.testing.assert_close(both.source_probs, expected, atol=1e-5, rtol=1e-5)
    assert not torch.allclose(once.expected_target, both.expected_target)  # it did read twice


@torch.no_grad()
def test_every_reading_is_mirror_symmetric(toy: tuple) -> None:
    """Read both ways, a world mirrored with its sentence is predicted as the mirror image of the
    world's prediction, where the mirror table turns the sentence's words back (rows 0-2)."""
    _, _, batch, model, ids = toy
    rows = torch.arange(3)
    sub = batch.index(rows)
    assert torch.equal(ids[ids[sub.words]], sub.words)
    given = forward(model, sub, ids, MirrorAverage.EVERY)
    flipped = forward(model, _mirrored(sub, ids), ids, MirrorAverage.EVERY)
    torch.testing.assert_close(flipped.source_probs, given.source_probs, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(
        _back(flipped.expected_target), given.expected_target, atol=1e-5, rtol=1e-5
    )


def test_a_run_reads_both_ways_when_its_config_says_so(toy: tuple) -> None:
    cfg, vocab, batch, model, ids = toy

    def read(choice: MirrorAverage) -> TrainedModel:
        chosen = dataclasses.replace(
            cfg, model=dataclasses.replace(cfg.model, mirror_average=choice)
        )
        return TrainedModel(None, chosen, vocab, model, 0)  # type: ignore[arg-type]

    one_way, both_ways = read(MirrorAverage.NONE), read(MirrorAverage.SIDES)
    assert one_way.mirror_ids is None and both_ways.mirror_ids is not None
    assert torch.equal(both_ways.mirror_ids, ids)
    with torch.no_grad():
        expected = forward(model, batch, ids, MirrorAverage.SIDES).expected_target  # (B, 3)
    got = predict([both_ways], batch).target  # (B, 3) metres
    assert torch.allclose(torch.from_numpy(got), expected * BLOCK_LENGTH, atol=1e-5)
    assert not torch.allclose(
        torch.from_numpy(predict([one_way], batch).target), torch.from_numpy(got)
    )


def test_the_config_key_takes_its_choices_only() -> None:
    assert load_config("best", ["model.mirror_average=sides"]).model.mirror_average == "sides"
    assert load_config("full").model.mirror_average == MirrorAverage.NONE
    with pytest.raises(ConfigError, match="none, every, sides"):
        load_config("best", ["model.mirror_average=true"])
