"""The Bisk et al. (2016) baselines and the floors: the towers, the head and the losses by hand,
training (shapes, padding and gradients of every config are in test_registry.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from toys import forward as _forward
from toys import tiny_config, toy_batch

from blockmover.constants import BLOCK_LENGTH
from blockmover.data import Example
from blockmover.experiments.floors import centre_floor, random_source_floor
from blockmover.losses import build_source_loss, expectation_loss, source_position_loss
from blockmover.model import build_model
from blockmover.model.baselines import BiskBaseline, Tower, nearest_block_logits, soft_reference
from blockmover.predict import load_run, predict
from blockmover.train import selection_score, train


def test_towers_share_nothing_and_only_the_rnn_clips():
    vocab, _ = toy_batch()
    ffn = build_model(tiny_config("bisk-ffn").model, len(vocab))
    rnn = build_model(tiny_config("bisk-rnn").model, len(vocab))
    assert isinstance(ffn, BiskBaseline) and isinstance(rnn, BiskBaseline)
    source = {id(p) for p in rnn.source_tower.parameters()}
    assert source.isdisjoint(id(p) for p in rnn.target_tower.parameters())
    assert ffn.clip_groups() == [[], []]
    towers = [rnn.source_tower, rnn.target_tower]
    lstms = [[id(p) for p in tower.encoder.lstm.parameters()] for tower in towers]
    assert [[id(p) for p in group] for group in rnn.clip_groups()] == lstms  # a group per tower
    assert rnn.parts() == {"source": rnn.source_tower, "target": rnn.target_tower}


def test_source_is_the_nearest_real_block():
    blocks = torch.tensor([[[0.0, 0, 0], [2.0, 0, 0], [5.0, 0, 0], [1.2, 0, 0]]])  # (1, 4, 3)
    mask = torch.tensor([[True, True, True, False]])  # the padded block is nearest: never chosen
    logits = nearest_block_logits(torch.tensor([[1.3, 0.0, 0.0]]), blocks, mask)
    assert logits.argmax(-1).item() == 1
    torch.testing.assert_close(logits[0, :3], -torch.tensor([1.69, 0.49, 13.69]))

    cfg = tiny_config("bisk-ffn")
    vocab, batch = toy_batch(size=4, blocks=6)
    out = _forward(build_model(cfg.model, len(vocab)).eval(), batch)
    distance = torch.cdist(out.source_position[:, None, :], out.block_positions)[:, 0]  # (B, N)
    assert torch.equal(out.source_probs.argmax(-1), distance.argmin(-1))


class _ZeroSentence(torch.nn.Module):
    dim = 2

    def forward(self, words, lengths):
        return torch.zeros(len(words), self.dim)  # (B, 2)


def test_tower_is_reference_plus_offset_by_hand():
    tower = Tower(_ZeroSentence())
    head = tower.head
    with torch.no_grad():
        head.slots.weight.zero_()
        head.slots.bias.copy_(torch.log(torch.tensor([1.0, 3.0, 9.0, *[1.0] * 17])))
        head.directions.weight.zero_()
        head.directions.bias.copy_(torch.log(torch.tensor([1.0, 0, 0, 0, 0, 0, 0, 0, 3.0])))
        head.direction_map.weight.zero_()
        head.direction_map.weight[:, 0] = torch.tensor([1.0, 0.0, 0.0])  # unit 0: right
        head.direction_map.weight[:, 8] = torch.tensor([0.0, 0.0, -2.0])  # unit 8: 2 blocks down
    blocks = torch.tensor([[[0.0, 0.5, 0.0], [4.0, 0.5, 0.0], [0.0, 0.5, 4.0], [9.0, 9.0, 9.0]]])
    mask = torch.tensor([[True, True, False, True]])  # slot 2 is padding: its weight 9 is dropped
    words = torch.ones(1, 3, dtype=torch.long)
    _, slot_logits, offset, position = tower(words, torch.tensor([3]), blocks, mask)
    # slots 0, 1, 3 weigh 1, 3, 1 out of 5; direction units 0 and 8 weigh 1/4 and 3/4
    reference = torch.tensor([[(3 * 4.0 + 9.0) / 5, (0.5 * 4 + 9.0) / 5, 9.0 / 5]])
    torch.testing.assert_close(soft_reference(slot_logits, blocks), reference)
    torch.testing.assert_close(offset, torch.tensor([[0.25, 0.0, -1.5]]))
    torch.testing.assert_close(position, reference + torch.tensor([[0.25, 0.0, -1.5]]))


def test_losses_are_the_squared_errors_by_hand():
    cfg = tiny_config("bisk-rnn")
    vocab, batch = toy_batch(size=2, blocks=3)
    out = _forward(build_model(cfg.model, len(vocab)).eval(), batch)
    gold = out.block_positions[torch.arange(2), batch.source]  # (2, 3)
    by_hand = ((gold - out.source_position) ** 2).sum(-1).mean()
    torch.testing.assert_close(source_position_loss(out, batch.source), by_hand)
    target = batch.target / BLOCK_LENGTH
    predicted = out.expected_target  # the target tower's reference + offset
    torch.testing.assert_close(
        expectation_loss(out, target), ((target - predicted) ** 2).sum(-1).mean()
    )
    assert build_source_loss("position") is source_position_loss
    with pytest.raises(ValueError, match="nll, position"):
        build_source_loss("hinge")


def _example(world, source, target):
    world = np.asarray(world, dtype=float)
    return Example("toy", 0, 0, "move it", world, source, np.asarray(target, dtype=float))


def test_floors_on_a_hand_made_case():
    b = BLOCK_LENGTH
    examples = [
        _example([[0, 0.1, 0], [3 * b, 0.1, 0]], 0, [3 * b, 0.1, 0]),  # 3 blocks from the centre
        _example([[0, 0.1, 0], [0, 0.1, b], [0, 0.1, 2 * b], [0, 0.1, 3 * b]], 1, [0, 0.1, -b]),
    ]
    centre = centre_floor(examples)
    assert centre == pytest.approx({"target_mean": 2.0, "target_median": 2.0})
    floor = random_source_floor(examples, seed=0)
    assert floor["source_acc"] == pytest.approx((1 / 2 + 1 / 4) / 2)  # the exact expectation
    assert set(floor) == {"source_acc", "source_mean", "source_median", "draw_source_acc"}
    assert 0 <= floor["source_mean"] <= 3 and floor["draw_source_acc"] in (0, 0.5, 1)


def test_dev_loss_selection():
    assert selection_score({"loss": 3.5, "source_acc": 0.1, "target_mean": 4.0}, "dev_loss") == 3.5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bisk-ffn", "bisk-rnn"])
def test_trains_through_the_harness(name, tmp_path, data_dir):
    cfg = tiny_config(name, ["train.epochs=2", "train.batch_size=128", "train.threads=1"])
    run = train(cfg, tmp_path / name, data_dir=data_dir, progress=False)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [0, 1]
    assert all(np.isfinite(r["dev_loss"]) and r["selection"] == r["dev_loss"] for r in rows)
    best = min(rows, key=lambda r: r["dev_loss"])
    assert best["best"]
    member = load_run(run)
    assert member.epoch == best["epoch"]
    _, batch = toy_batch(size=2, blocks=10)
    pred = predict([member], batch)
    assert pred.source.shape == (2,) and pred.target.shape == (2, 3)
