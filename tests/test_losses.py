"""Losses against hand-computed values; the annealing schedule; REINFORCE vs the exact gradient."""

from __future__ import annotations

import pytest
import torch

from blockmover.config import LossConfig, SourceLoss, TargetLoss
from blockmover.losses import (
    Criterion,
    Stage,
    annealing_schedule,
    expectation_loss,
    reinforce_gradient_estimate,
    sample_targets,
    source_loss,
)
from blockmover.model.output import ModelOutput


def _output(reference_logits, offset_mean, positions, source_logits=None):
    return ModelOutput(
        source_logits=source_logits
        if source_logits is not None
        else torch.zeros_like(reference_logits),
        reference_logits=reference_logits,
        offset_mean=offset_mean,
        block_positions=positions,
        offset_sentence=torch.zeros(len(offset_mean), 1),
    )


def test_expectation_loss_hand_computed():
    positions = torch.tensor([[[0.0, 0, 0], [2.0, 0, 0]]])
    out = _output(torch.zeros(1, 2), torch.tensor([[0.0, 1.0, 0.0]]), positions)  # E[R] = (1, 0, 0)
    target = torch.tensor([[1.0, 1.0, 2.0]])
    assert expectation_loss(out, target).item() == pytest.approx(4.0)


def test_source_loss_hand_computed():
    logits = torch.log(torch.tensor([[0.25, 0.75]]))
    out = _output(torch.zeros(1, 2), torch.zeros(1, 3), torch.zeros(1, 2, 3), logits)
    assert source_loss(out, torch.tensor([1])).item() == pytest.approx(
        -torch.log(torch.tensor(0.75)).item()
    )


def test_annealing_schedule_stages():
    cfg = LossConfig(
        target="sampling", anneal=True, anneal_expectation_epochs=3, anneal_stage_epochs=2
    )
    stages = [s.samples for s in annealing_schedule(cfg, 30)]
    assert stages[:3] == [0, 0, 0]  # expectation first
    assert stages[3:23] == [n for n in [20, 15, 10, 8, 6, 5, 4, 3, 2, 1] for _ in range(2)]
    assert stages[23:] == [1] * 7  # then the one-sample sampling loss
    assert [
        s.samples for s in annealing_schedule(LossConfig(target="sampling", anneal=False), 4)
    ] == [1] * 4
    assert [s.samples for s in annealing_schedule(LossConfig(), 4)] == [0] * 4
    assert (
        annealing_schedule(cfg, 30)[0].name == "expectation"
        and annealing_schedule(cfg, 30)[3].name == "sampling-N20"
    )


@pytest.mark.parametrize("samples", [1, 3])
def test_reinforce_converges_to_the_exact_gradient(samples):
    """grad E||t - mean of N (r + o)|| by REINFORCE approaches the exact gradient as K grows.

    The exact gradient: enumerate every tuple of N reference blocks (2 blocks, so 2^N tuples), and
    integrate the Gaussian offsets with the reparameterised gradient over a large fixed sample.
    """
    torch.manual_seed(0)
    positions = torch.tensor([[[0.0, 0, 0], [3.0, 1.0, 0]]])
    target = torch.tensor([[1.0, 0.0, 2.0]])
    sigma = 0.7
    logits = torch.tensor([[0.3, -0.2]], requires_grad=True)
    mean = torch.tensor([[0.5, 0.0, 0.5]], requires_grad=True)

    # Exact (up to a 400k-sample pathwise integral over the offsets).
    probs = torch.softmax(logits, -1)[0]
    tuples = torch.cartesian_prod(*[torch.arange(2)] * samples).view(-1, samples)  # (2^N, N)
    noise = torch.randn(400_000, samples, 3, generator=torch.Generator().manual_seed(1))
    exact = 0.0
    for picks in tuples:
        p = probs[picks].prod()
        predicted = positions[0, picks].mean(0) + mean[0] + sigma * noise.mean(1)  # (S, 3)
        exact = exact + p * torch.linalg.vector_norm(target[0] - predicted, dim=-1).mean()
    exact_grad = torch.autograd.grad(exact, [logits, mean])
    exact_grad = torch.cat([g.flatten() for g in exact_grad])

    errors = []
    for groups in (100, 10_000, 400_000):
        out = _output(logits, mean, positions)
        surrogate = reinforce_gradient_estimate(
            out, target, groups, samples, sigma, torch.Generator().manual_seed(2)
        )
        grad = torch.cat([g.flatten() for g in torch.autograd.grad(surrogate, [logits, mean])])
        errors.append((grad - exact_grad).norm().item())
    assert errors[2] < errors[0]
    assert errors[2] < 0.05 * exact_grad.norm().item() + 0.01


def _toy_output():
    positions = torch.tensor([[[0.0, 0, 0], [2.0, 0, 0]], [[1.0, 0, 1], [0.0, 0, 3.0]]])
    return _output(
        torch.tensor([[0.2, -0.1], [0.0, 0.5]]),
        torch.tensor([[0.0, 1.0, 0.0], [0.5, 0.0, -0.5]]),
        positions,
        torch.tensor([[1.0, 0.0], [0.0, 2.0]]),
    )


def test_criterion_weighs_its_named_losses_into_the_total():
    out, source, target = (
        _toy_output(),
        torch.tensor([0, 0]),
        torch.tensor([[1.0, 1, 2], [0, 0, 1]]),
    )
    criterion = Criterion(LossConfig(source_weight=3.0), sentence_dim=1)
    losses = criterion(out, source, target, Stage(0), torch.Generator())
    assert {"source", "target", "baseline", "total"} <= set(losses)
    torch.testing.assert_close(losses["source"], source_loss(out, source))
    torch.testing.assert_close(losses["target"], expectation_loss(out, target))
    assert losses["baseline"].item() == 0.0
    torch.testing.assert_close(losses["total"], 3.0 * losses["source"] + losses["target"])

    sampling = Criterion(LossConfig(target=TargetLoss.SAMPLING, source_weight=3.0), 1)
    with torch.no_grad():
        sampling.baseline.bias.fill_(0.5)  # b = 0.5, so the baseline's error is not 0
    losses = sampling(out, source, target, Stage(2), torch.Generator().manual_seed(0))
    assert losses["baseline"].item() > 0
    expected = 3.0 * losses["source"] + losses["target"] + losses["baseline"]
    torch.testing.assert_close(losses["total"], expected)


def test_criterion_in_eval_mode_gives_the_objective():
    """Dev scoring reads `total` in eval mode: L_exp itself, or L_N estimated by the same
    samples, never the REINFORCE surrogate or the baseline's error."""
    out, source, target = (
        _toy_output(),
        torch.tensor([1, 0]),
        torch.tensor([[1.0, 1, 2], [0, 0, 1]]),
    )
    cfg = LossConfig(target=TargetLoss.SAMPLING, source_weight=2.0, samples=4)
    criterion = Criterion(cfg, sentence_dim=1).eval()
    expectation = criterion(out, source, target, Stage(0), torch.Generator())
    torch.testing.assert_close(
        expectation["total"], 2.0 * source_loss(out, source) + expectation_loss(out, target)
    )
    losses = criterion(out, source, target, Stage(3), torch.Generator().manual_seed(5))
    predicted, _ = sample_targets(out, 4, 3, cfg.offset_std, torch.Generator().manual_seed(5))
    distance = torch.linalg.vector_norm(target[:, None, :] - predicted, dim=-1).mean()
    assert losses["baseline"].item() == 0.0
    torch.testing.assert_close(losses["total"], 2.0 * source_loss(out, source) + distance)


def test_criterion_reads_loss_source():
    out = _toy_output()
    out.source_position = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 1.0]])
    criterion = Criterion(LossConfig(source=SourceLoss.POSITION, source_weight=1.0), 1)
    losses = criterion(out, torch.tensor([1, 0]), torch.zeros(2, 3), Stage(0), torch.Generator())
    assert losses["source"].item() == pytest.approx((4.0 + 0.0) / 2)  # (2, 0, 0) off, then exact


def test_a_target_weight_scales_each_instructions_target_terms_and_not_its_source():
    out, source, target = (
        _toy_output(),
        torch.tensor([0, 1]),
        torch.tensor([[1.0, 1, 2], [0, 0, 1]]),
    )
    gold = torch.tensor([[True, False], [False, True]])
    cfg = LossConfig(reference_weight=1.0)
    criterion = Criterion(cfg, sentence_dim=1)
    plain = criterion(out, source, target, Stage(0), torch.Generator(), gold)
    ones = criterion(out, source, target, Stage(0), torch.Generator(), gold, torch.ones(2))
    for name in ("source", "target", "reference", "total", "target_distance"):
        assert torch.equal(plain[name], ones[name])  # weights of 1 change no bit
    half = criterion(out, source, target, Stage(0), torch.Generator(), gold, torch.tensor([1, 0.5]))
    assert torch.equal(half["source"], plain["source"])
    assert torch.equal(half["target_distance"], plain["target_distance"])  # logged unweighted
    squared = ((target - out.expected_target) ** 2).sum(-1)  # (B,)
    torch.testing.assert_close(half["target"], (squared * torch.tensor([1, 0.5])).mean())
    assert half["reference"] < plain["reference"]


def test_a_target_weight_of_zero_takes_the_instructions_target_gradient_away():
    offset = torch.zeros(2, 3, requires_grad=True)
    out = _output(torch.zeros(2, 2), offset, torch.ones(2, 2, 3))
    criterion = Criterion(LossConfig(), sentence_dim=1)
    target = torch.tensor([[1.0, 1, 2], [0, 0, 1]])
    losses = criterion(
        out,
        torch.tensor([0, 0]),
        target,
        Stage(0),
        torch.Generator(),
        None,
        torch.tensor([1.0, 0.0]),
    )
    losses["target"].backward()
    assert offset.grad is not None
    assert offset.grad[0].abs().sum() > 0 and torch.equal(offset.grad[1], torch.zeros(3))
