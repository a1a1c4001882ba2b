"""blockmover.optim.Adam against torch.optim.Adam: the same updates bit for bit, each other's
resume states, clear errors for a state that does not fit, and no torch._dynamo import."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import pytest
import torch
from torch import nn
from toys import imports_torch_dynamo

from blockmover.config import AdamKernel, LrSchedule
from blockmover.optim import LR_SCHEDULES, Adam, epoch_lr


def _model(seed: int = 0) -> nn.Sequential:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(5, 7), nn.Tanh(), nn.Linear(7, 3), nn.Linear(3, 2))


def _steps(model: nn.Module, optimizer, steps: range, frozen_until: int = 3) -> None:
    """Gradients from a fixed stream; the last layer gets none for its first steps (its state
    then starts later, as torch.optim.Adam's does)."""
    for step in steps:
        generator = torch.Generator().manual_seed(100 + step)
        x = torch.randn(4, 5, generator=generator)
        hidden = model[2](model[1](model[0](x)))  # type: ignore[index]
        out = model[3](hidden) if step >= frozen_until else hidden  # type: ignore[index]
        optimizer.zero_grad(set_to_none=True)
        out.pow(2).sum().backward()
        optimizer.step()


def _same(a: nn.Module, b: nn.Module) -> bool:
    return all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))


@pytest.mark.parametrize("weight_decay", [0.0, 1e-2])
def test_updates_are_torch_adams_bit_for_bit(weight_decay: float) -> None:
    ours, theirs = _model(), _model()
    _steps(ours, Adam(ours.parameters(), lr=1e-2, weight_decay=weight_decay), range(12))
    reference = torch.optim.Adam(theirs.parameters(), lr=1e-2, weight_decay=weight_decay)
    _steps(theirs, reference, range(12))
    assert _same(ours, theirs)
    assert not torch.equal(ours[0].weight, _model()[0].weight)  # type: ignore[arg-type]  # it did train


@pytest.mark.parametrize("first, second", [("ours", "torch"), ("torch", "ours")])
def test_resume_states_cross_load(first: str, second: str) -> None:
    make: dict[str, Callable[[nn.Module], Any]] = {
        "ours": lambda m: Adam(m.parameters(), lr=1e-2, weight_decay=1e-3),
        "torch": lambda m: torch.optim.Adam(m.parameters(), lr=1e-2, weight_decay=1e-3),
    }
    straight = _model()
    _steps(straight, make["torch"](straight), range(10))
    resumed = _model()
    optimizer = make[first](resumed)
    _steps(resumed, optimizer, range(2))  # the last layer has no state yet
    state = optimizer.state_dict()
    copy = _model()
    copy.load_state_dict(resumed.state_dict())
    later = make[second](copy)
    later.load_state_dict(state)
    _steps(copy, later, range(2, 10))
    assert _same(copy, straight)


def test_a_state_that_does_not_fit_is_refused() -> None:
    model = _model()
    optimizer = Adam(model.parameters())
    _steps(model, optimizer, range(4))
    state = optimizer.state_dict()
    other = Adam(nn.Linear(5, 7).parameters())
    with pytest.raises(ValueError, match="for 6 tensors, this model has 2"):
        other.load_state_dict(state)
    state["state"][0]["exp_avg"] = torch.zeros(2, 2)
    with pytest.raises(ValueError, match="exp_avg of shape"):
        Adam(_model().parameters()).load_state_dict(state)
    with pytest.raises(ValueError, match="one parameter group"):
        Adam(_model().parameters()).load_state_dict({"state": {}, "param_groups": []})
    with pytest.raises(ValueError, match="not a mapping"):  # a crafted file, not a traceback
        Adam(_model().parameters()).load_state_dict({**state, "state": []})


def test_training_with_it_does_not_import_torch_dynamo() -> None:
    code = (
        "import torch\n"
        "from blockmover.optim import Adam\n"
        "m = torch.nn.Linear(3, 2); o = Adam(m.parameters())\n"
        "m(torch.ones(1, 3)).sum().backward(); o.step(); o.zero_grad()\n"
    )
    assert not imports_torch_dynamo(code)


def test_the_fused_kernel_makes_the_same_update_up_to_rounding() -> None:
    reference, fused = _model(), _model()
    _steps(reference, Adam(reference.parameters(), lr=1e-2, weight_decay=1e-2), range(12))
    optimizer = Adam(fused.parameters(), lr=1e-2, weight_decay=1e-2, kernel=AdamKernel.FUSED)
    _steps(fused, optimizer, range(12))
    for p, q in zip(reference.parameters(), fused.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    assert optimizer.state_dict()["param_groups"][0]["fused"] is True


def test_the_cosine_schedule_falls_from_one_towards_zero_and_constant_keeps_the_rate() -> None:
    assert LR_SCHEDULES[LrSchedule.COSINE](0, 1) == 1.0  # one epoch: the rate itself
    for epochs in (2, 20, 30):
        factors = [LR_SCHEDULES[LrSchedule.COSINE](e, epochs) for e in range(epochs)]
        assert factors[0] == 1.0
        assert all(a > b for a, b in itertools.pairwise(factors))  # strictly falling
        assert 0.0 < factors[-1] < 0.5 + 1e-12  # never 0, and past the middle by the end
        # Halfway through the epochs it takes half the rate (the cosine's middle).
        if epochs % 2 == 0:
            assert factors[epochs // 2] == pytest.approx(0.5)
    for schedule in LR_SCHEDULES:  # every schedule starts at the configured rate
        assert epoch_lr(3e-4, schedule, 0, 20) == pytest.approx(3e-4)
    assert epoch_lr(1e-3, LrSchedule.CONSTANT, 17, 20) == 1e-3  # the value itself, unrounded
    assert epoch_lr(1e-3, LrSchedule.COSINE, 19, 20) == pytest.approx(1e-3 * 0.0061558, rel=1e-4)


@pytest.mark.slow
def test_a_run_steps_at_its_epochs_scheduled_rate_through_a_resume(tmp_path, data_dir) -> None:
    """Each Adam step of epoch e uses lr(e); a run stopped after its first epoch and resumed
    ends with the uninterrupted run's weights bit for bit (the rate needs no saved state)."""
    from toys import TINY

    from blockmover.checkpoint import LAST, load_weights
    from blockmover.config import load_config
    from blockmover.train import train

    seen: list[float] = []
    step = Adam.step

    def recording(self: Adam) -> None:
        seen.append(self.group["lr"])
        step(self)

    def stop_after_first(row: dict[str, Any]) -> None:
        raise KeyboardInterrupt  # as a Ctrl-C after the first epoch's state is saved

    cfg = load_config(
        "full", [*TINY, "train.batch_size=512", "train.lr_schedule=cosine", "train.epochs=3"]
    )
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Adam, "step", recording)
        train(cfg, tmp_path / "straight", data_dir, progress=False)
        steps = len(seen) // 3
        expected = [epoch_lr(1e-3, LrSchedule.COSINE, e, 3) for e in range(3)]
        assert expected[0] > expected[1] > expected[2] > 0
        assert seen == [rate for rate in expected for _ in range(steps)]
        with pytest.raises(KeyboardInterrupt):
            train(cfg, tmp_path / "resumed", data_dir, progress=False, on_epoch=stop_after_first)
        seen.clear()
        train(cfg, tmp_path / "resumed", data_dir, progress=False)
        assert seen == [rate for rate in expected[1:] for _ in range(steps)]
    straight = load_weights(tmp_path / "straight" / LAST)[0]
    resumed = load_weights(tmp_path / "resumed" / LAST)[0]
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)
