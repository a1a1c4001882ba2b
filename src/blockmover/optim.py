"""Adam, as torch.optim.Adam computes it, without torch.optim.Optimizer (for start-up time).

The paper trains with Adam (section "Training Details"). torch.optim.Adam's constructor
(`Optimizer.add_param_group`, wrapped by `torch._disable_dynamo`) and its `step` import
torch._dynamo, which takes about 1 s of a trainer's start (docs/speed.md):
most of what a trainer spent between `import torch` and its first epoch. `Adam` below keeps the
same state and makes the call that `torch.optim.Adam.step` makes, `torch.optim.adam.adam`
(torch's own update, not a re-implementation), with torch's foreach kernel where torch.optim.Adam
would loop over the tensors in Python (`ADAM_KERNELS`: the same per-tensor kernels), so its
updates are bit-identical to torch.optim.Adam's on a CPU (`tests/test_optim.py` compares them
step by step), and its
`state_dict` has torch.optim.Adam's layout, so the resume states of run folders written with
torch.optim.Adam load into it and the other way round.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any, cast

import torch
from torch.optim.adam import adam as adam_update

from blockmover.config import AdamKernel, LrSchedule

ADAM_KERNELS: dict[AdamKernel, dict[str, bool | None]] = {
    AdamKernel.SINGLE_TENSOR: {"foreach": True, "fused": None},
    AdamKernel.FUSED: {"foreach": False, "fused": True},
}
"""`train.adam_kernel` -> the kernel arguments of `torch.optim.adam.adam`.

`single-tensor` gives the numbers of what torch.optim.Adam picks for CPU tensors, the
single-tensor loop (a Python loop of element-wise ops per tensor, memory-bound). It makes them
with torch's foreach kernel, which on a CPU runs the same per-tensor kernels in a C++ loop. The
parameters are the same bit for bit (`tests/test_optim.py`), and a step is 0.3-1.5 ms faster for
`full`'s 18 tensors and `best`'s 73 (`benchmarks/adam_kernels.py`, whose `loop` is the Python
loop; docs/speed.md). In whole epochs of `best` that is below the machine's drift.

`fused` makes one pass over each tensor (1.1-1.8 ms a step), its parameters within ~3e-8 of the
loop's after 40 steps."""


LR_SCHEDULES: dict[LrSchedule, Callable[[int, int], float]] = {
    LrSchedule.CONSTANT: lambda epoch, epochs: 1.0,
    LrSchedule.COSINE: lambda epoch, epochs: (1.0 + math.cos(math.pi * epoch / epochs)) / 2.0,
}
"""`train.lr_schedule` -> the factor on `train.lr` of epoch `epoch` (0-based) of `epochs`.

Beyond the paper, whose Adam keeps one rate. `cosine` (SGDR's annealing without restarts,
Loshchilov & Hutter 2017, by epoch): 1 at the first epoch, falling to (1 + cos(pi (E-1) / E)) / 2
at the last (0.006 for 20 epochs), never 0. A function of the epoch alone, so a resumed run
needs no state for it (`resume`); a run resumed with another `train.epochs` follows the new
count's schedule from the epoch it resumes at."""


def epoch_lr(lr: float, schedule: LrSchedule, epoch: int, epochs: int) -> float:
    """The learning rate of epoch `epoch` of `epochs`: `lr` times the schedule's factor (under
    `constant` 1.0, and `lr * 1.0` is `lr` exactly, so the paper's configs keep their numbers
    bit for bit)."""
    return lr * LR_SCHEDULES[LrSchedule(schedule)](epoch, epochs)


class Adam:
    """One parameter group; betas, eps and L2 weight decay as torch.optim.Adam's defaults; the
    update by torch's `kernel` (`ADAM_KERNELS`)."""

    def __init__(
        self,
        params: Iterable[torch.nn.Parameter],
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        kernel: AdamKernel = AdamKernel.SINGLE_TENSOR,
    ) -> None:
        self.params = list(params)
        if not self.params:
            raise ValueError("Adam got an empty parameter list")
        self.group: dict[str, Any] = {
            "lr": lr,
            "betas": betas,
            "eps": eps,
            "weight_decay": weight_decay,
            "amsgrad": False,
            "maximize": False,
            **ADAM_KERNELS[AdamKernel(kernel)],
            "capturable": False,
            "differentiable": False,
            "decoupled_weight_decay": False,
        }
        # Per parameter index, created at its first gradient as torch.optim.Adam does.
        self.state: dict[int, dict[str, torch.Tensor]] = {}

    def set_lr(self, lr: float) -> None:
        """The rate of the steps from now on (`train.lr_schedule`, set at each epoch's start)."""
        self.group["lr"] = lr

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient (torch.optim.Adam.step on a CPU)."""
        with_grad = [i for i, p in enumerate(self.params) if p.grad is not None]
        for i in with_grad:
            if i not in self.state:
                p = self.params[i]
                self.state[i] = {
                    "step": torch.tensor(0.0, dtype=torch.float32),
                    "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                    "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format),
                }
        params: list[torch.Tensor] = [self.params[i] for i in with_grad]
        grads = [cast(torch.Tensor, p.grad) for p in params]
        group = self.group
        beta1, beta2 = group["betas"]
        adam_update(
            params,
            grads,
            [self.state[i]["exp_avg"] for i in with_grad],
            [self.state[i]["exp_avg_sq"] for i in with_grad],
            [],
            [self.state[i]["step"] for i in with_grad],
            foreach=group["foreach"],
            capturable=group["capturable"],
            differentiable=group["differentiable"],
            fused=group["fused"],
            grad_scale=None,
            found_inf=None,
            has_complex=any(torch.is_complex(p) for p in params),
            decoupled_weight_decay=group["decoupled_weight_decay"],
            amsgrad=group["amsgrad"],
            beta1=beta1,
            beta2=beta2,
            lr=group["lr"],
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            maximize=group["maximize"],
        )

    def state_dict(self) -> dict[str, Any]:
        """torch.optim.Adam's layout: `state` by parameter index, one `param_groups` entry."""
        return {
            "state": {i: dict(s) for i, s in sorted(self.state.items())},
            "param_groups": [{**self.group, "params": list(range(len(self.params)))}],
        }

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Load the moments and step counts of a state of this layout (from here or
        torch.optim.Adam); ValueError if it does not fit these parameters."""
        groups = saved.get("param_groups") if isinstance(saved, dict) else None
        if not isinstance(groups, list) or len(groups) != 1:
            raise ValueError("the optimizer state does not hold one parameter group")
        indices = groups[0].get("params") if isinstance(groups[0], dict) else None
        if not isinstance(indices, list) or len(indices) != len(self.params):
            raise ValueError(
                f"the optimizer state is for {len(indices or [])} tensors, "
                f"this model has {len(self.params)}"
            )
        entries = saved.get("state", {})
        if not isinstance(entries, dict):
            raise ValueError("the optimizer state's `state` is not a mapping")
        position = {index: n for n, index in enumerate(indices)}
        state: dict[int, dict[str, torch.Tensor]] = {}
        for index, entry in entries.items():
            if index not in position or not isinstance(entry, dict):
                raise ValueError(f"the optimizer state names an unknown tensor {index!r}")
            p = self.params[position[index]]
            step = entry.get("step")
            if not isinstance(step, torch.Tensor) or step.dim() != 0:
                raise ValueError(f"the optimizer state of tensor {index} has no step count")
            moments = {}
            for key in ("exp_avg", "exp_avg_sq"):
                value = entry.get(key)
                if not isinstance(value, torch.Tensor) or value.shape != p.shape:
                    raise ValueError(
                        f"the optimizer state of tensor {index} has no {key} of shape "
                        f"{tuple(p.shape)}"
                    )
                moments[key] = value.to(dtype=p.dtype, device=p.device)
            state[position[index]] = {"step": step, **moments}
        # The settings (lr, betas, ...) stay the constructor's: a run resumes only with its own
        # config (`resume.resumable`), so a file's copy of them adds nothing to trust.
        self.state = state
