"""Per-axis references (`model.axis_references`) and the Euclidean expectation loss
(`loss.target_distance`): what each changes, and that off they change nothing."""

from __future__ import annotations

import pytest
import torch
from toys import forward, tiny_config, toy_batch

from blockmover.config import ConfigError, TargetDistance, load_config
from blockmover.constants import BLOCK_LENGTH
from blockmover.features import gold_references
from blockmover.losses import Criterion, Stage, expectation_loss
from blockmover.model import build_model
from blockmover.model.output import (
    ModelOutput,
    expected_target,
    most_probable_reference_target,
)

AXES = ["model.axis_references=true"]


def _output(reference_logits, axis_logits=None):
    """Three blocks at x = 0, 1, 2 and z = 10, 20, 30 with a zero offset."""
    positions = torch.tensor([[[0.0, 0.5, 10.0], [1.0, 0.5, 20.0], [2.0, 0.5, 30.0]]])
    return ModelOutput(
        source_logits=torch.zeros(1, 3),
        reference_logits=torch.tensor([reference_logits]),
        offset_mean=torch.zeros(1, 3),
        block_positions=positions,
        offset_sentence=None,
        axis_reference_logits=None if axis_logits is None else torch.tensor([axis_logits]),
    )


def test_each_axis_reads_its_own_reference():
    """x from block 1 and z from block 2, whatever the one reference says."""
    big = 30.0
    axis = [[0.0, 0.0, 0.0], [big, big, 0.0], [0.0, 0.0, big]]  # (N, 3): block 1 x/y, 2 z
    out = _output([big, 0.0, 0.0], axis)
    torch.testing.assert_close(expected_target(out), torch.tensor([[1.0, 0.5, 30.0]]))
    torch.testing.assert_close(
        most_probable_reference_target(out), torch.tensor([[1.0, 0.5, 30.0]])
    )
    assert out.reference_probs.argmax().item() == 0  # the one reference is left as it was


def test_without_axis_logits_every_axis_reads_the_one_reference():
    out = _output([0.0, 3.0, 1.0])
    probs = out.reference_probs  # (1, 3)
    assert torch.equal(out.axis_reference_probs, probs[:, :, None].expand(1, 3, 3))
    torch.testing.assert_close(
        out.expected_reference, (probs[:, :, None] * out.block_positions).sum(1)
    )
    assert most_probable_reference_target(out).tolist() == [[1.0, 0.5, 20.0]]


def test_a_new_model_starts_as_the_one_reference_model():
    """The departures' last layer starts at zero: every axis reads P(R) itself, and the
    offset and target are the one-reference model's."""
    vocab, batch = toy_batch(size=3, blocks=6, labeled=True)
    axes = build_model(tiny_config("labeled", AXES).model, len(vocab)).eval()
    one_reference = tiny_config("labeled", ["model.axis_references=false"])
    one = build_model(one_reference.model, len(vocab)).eval()
    shared = {k: v for k, v in axes.state_dict().items() if not k.startswith("axis_references")}
    one.load_state_dict(shared)
    out, base = forward(axes, batch), forward(one, batch)
    assert out.axis_reference_logits.shape == (3, 6, 3)
    assert base.axis_reference_logits is None
    torch.testing.assert_close(out.axis_reference_probs, base.axis_reference_probs)
    torch.testing.assert_close(out.expected_target, base.expected_target)


def test_the_departures_learn_from_the_target_loss():
    cfg = tiny_config("labeled", AXES)
    vocab, batch = toy_batch(size=4, blocks=5, labeled=True)
    model = build_model(cfg.model, len(vocab))
    criterion = Criterion(cfg.loss, model.sentence_dim)
    gold = gold_references(batch.world, batch.target, batch.source, batch.block_mask)
    target = batch.target / BLOCK_LENGTH
    losses = criterion(
        forward(model, batch), batch.source, target, Stage(0), torch.Generator(), gold
    )
    losses["total"].backward()
    assert model.axis_references.out.weight.grad.abs().sum() > 0
    # Zero at the start, the last layer passes no gradient to the layer before it yet.
    assert model.axis_references.hidden.weight.grad.abs().sum() == 0


def test_axis_references_need_the_expectation_loss():
    with pytest.raises(ConfigError, match="model.axis_references needs loss.target"):
        load_config("labeled", [*AXES, "loss.target=sampling"])


def test_euclidean_expectation_loss_is_the_mean_distance():
    out = _output([0.0, 0.0, 0.0])
    out.reference_logits[0] = torch.tensor([50.0, 0.0, 0.0])  # t_E = block 0
    target = torch.tensor([[3.0, 0.5, 14.0]])  # 3-4-5 from block 0
    squared = expectation_loss(out, target)
    euclidean = expectation_loss(out, target, TargetDistance.EUCLIDEAN)
    torch.testing.assert_close(squared, torch.tensor(25.0))
    torch.testing.assert_close(euclidean, torch.tensor(5.0))


def test_euclidean_loss_has_a_finite_gradient_at_zero_distance():
    offset = torch.zeros(1, 3, requires_grad=True)
    out = _output([50.0, 0.0, 0.0])
    out.offset_mean = offset
    loss = expectation_loss(out, torch.tensor([[0.0, 0.5, 10.0]]), TargetDistance.EUCLIDEAN)
    loss.backward()
    assert torch.isfinite(offset.grad).all() and loss.item() == pytest.approx(1e-3, rel=1e-2)
