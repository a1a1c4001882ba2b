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


@torch.no_grad()
def test_one_pass_over_both_readings_is_the_two_passes(toy: tuple, monkeypatch) -> None:
    """A small batch reads itself and its mirror image in one stacked pass; to rounding, that
    is the two passes a large batch runs."""
    from blockmover.model import output

    _, _, batch, model, ids = toy
    assert 2 * len(batch) <= output.ONE_PASS_ROWS  # the toy batch takes the one pass
    one = forward(model, batch, ids, MirrorAverage.SIDES)
    monkeypatch.setattr(output, "ONE_PASS_ROWS", 0)  # every batch as two passes
    two = forward(model, batch, ids, MirrorAverage.SIDES)
    for field in ("source_logits", "reference_logits", "axis_reference_logits", "offset_mean"):
        a, b = getattr(one, field), getattr(two, field)
        assert (a is None) == (b is None), field
        if a is not None:
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("dataset", ["blank", "labeled"])
def test_the_shipped_best_answers_the_same_in_one_pass_and_in_two(data_dir, dataset) -> None:
    """With the shipped `best`'s first member on dev: chunks of 32 instructions (one pass over
    each and its mirror image) give every source that chunks of 64 (two passes) give, and
    every target within 1e-4 m (each member runs so; an ensemble averages what they give)."""
    import numpy as np

    from blockmover.constants import LABELED_TABLE_Y, TABLE_Y
    from blockmover.data import load_split, make_batch
    from blockmover.evaluate import load_runs

    members = load_runs([])[:1]
    assert members[0].config.model.mirror_average != MirrorAverage.NONE
    batch = make_batch(load_split("dev", data_dir, dataset=dataset), members[0].vocab)
    table_y = LABELED_TABLE_Y if dataset == "labeled" else TABLE_Y
    two = predict(members, batch, chunk=64, table_y=table_y)
    one = predict(members, batch, chunk=32, table_y=table_y)
    np.testing.assert_array_equal(one.source, two.source)
    assert np.abs(one.target - two.target).max() <= 1e-4


def test_stacked_batches_keep_their_rows_and_refuse_half_labels(toy: tuple) -> None:
    _, _, batch, _, ids = toy
    mirrored = _mirrored(batch, ids)
    both = batch.stacked(mirrored)
    assert len(both) == 2 * len(batch)
    assert torch.equal(both.index(torch.arange(4, 8)).world, mirrored.world)
    labels = torch.zeros(*batch.block_mask.shape, 1, dtype=torch.long)  # (B, N, 1)
    with pytest.raises(ValueError, match="block labels"):
        dataclasses.replace(batch, labels=labels).stacked(mirrored)


def test_a_prediction_may_read_each_world_its_own_way(toy: tuple) -> None:
    """`mirror_average` asked for when predicting (`load(..., mirror_average=)`, the commands'
    `--mirror-average`) overrides the run's own and shares its weights."""
    from blockmover.errors import InputError
    from blockmover.predict import mirror_average_choice, read_both_ways

    cfg, vocab, batch, model, ids = toy
    one_way = dataclasses.replace(
        cfg, model=dataclasses.replace(cfg.model, mirror_average=MirrorAverage.NONE)
    )
    member = TrainedModel(None, one_way, vocab, model, 0)  # type: ignore[arg-type]
    assert member.mirror_ids is None
    assert read_both_ways(member, None) is member
    sides = read_both_ways(member, mirror_average_choice("sides"))
    assert sides.model is model and sides.mirror_ids is not None
    assert sides.config.model.mirror_average == MirrorAverage.SIDES
    assert read_both_ways(sides, MirrorAverage.NONE).mirror_ids is None
    with torch.no_grad():
        expected = forward(model, batch, ids, MirrorAverage.SIDES).expected_target  # (B, 3)
    got = torch.from_numpy(predict([sides], batch).target)  # (B, 3) metres
    torch.testing.assert_close(got, expected * BLOCK_LENGTH, atol=1e-5, rtol=1e-5)
    with pytest.raises(InputError, match="none, every, sides"):
        mirror_average_choice("both")


def test_the_commands_read_the_shipped_best_one_way_when_asked(data_dir, tmp_path) -> None:
    import json

    from typer.testing import CliRunner

    from blockmover.cli import app

    runner = CliRunner()
    lines = {}
    for choice in (None, "none"):
        args = ["evaluate", "--split", "dev", "--data-dir", str(data_dir)]
        result = runner.invoke(app, args + (["--mirror-average", choice] if choice else []))
        assert result.exit_code == 0, result.output
        lines[choice] = json.loads(result.stdout.strip().splitlines()[-1])
    assert lines[None]["mirror_average"] is None and lines["none"]["mirror_average"] == "none"
    assert lines["none"]["target_mean"] != lines[None]["target_mean"]  # best reads sides
    import blockmover

    assert blockmover.load().members[0].mirror_ids is not None
    assert blockmover.load(mirror_average="none").members[0].mirror_ids is None
    for command in ("predict", "evaluate", "probe", "serve"):
        result = runner.invoke(app, [command, "--mirror-average", "both"])
        assert result.exit_code == 2, (command, result.output)
        assert "error:" in result.output and "none, every, sides" in result.output


def test_a_result_says_how_its_world_was_read(toy: tuple) -> None:
    """`Result.mirror_average` (and so the server's answer) names the members' reading, and
    `mixed` for an ensemble of runs that read differently."""
    from blockmover.api import BlockMover
    from blockmover.predict import read_both_ways

    cfg, vocab, _, model, _ = toy
    one_way = dataclasses.replace(
        cfg, model=dataclasses.replace(cfg.model, mirror_average=MirrorAverage.NONE)
    )
    member = TrainedModel(None, one_way, vocab, model, 0)  # type: ignore[arg-type]
    sides = read_both_ways(member, MirrorAverage.SIDES)
    world = [[0.0, 0.0762, 0.0], [0.3, 0.0762, 0.1], [-0.2, 0.0762, 0.3]]
    for members, reading in (([member], "none"), ([sides], "sides"), ([member, sides], "mixed")):
        result = BlockMover(members).predict(world, "move the left block right")
        assert result.mirror_average == reading
        assert result.to_dict()["mirror_average"] == reading
