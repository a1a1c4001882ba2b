"""One Adam step over a config's parameters with each of torch's kernels (`train.adam_kernel`;
issue 14): what the kernel alone costs, apart from the epoch's other work and this machine's
drift between runs.

    python benchmarks/adam_kernels.py [--configs full best] [--steps 40]

The kernels alternate step by step on copies of the same parameters and fixed random
gradients; prints one JSON object, the median milliseconds a step per config and kernel, and
the largest difference between the kernels' parameters after the steps. Not a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from blockmover.config import AdamKernel, load_config
from blockmover.model import build_model
from blockmover.optim import Adam

VOCABULARY = 900  # about the train vocabulary's size


LOOP = "loop"  # not a config choice: torch.optim.Adam's Python loop on a CPU, measured beside them


def time_kernels(config: str, steps: int) -> dict:
    """Median milliseconds a step of each kernel, alternating step by step, and how far each
    kernel's parameters end from `single-tensor`'s. `loop` is what torch.optim.Adam runs for CPU
    tensors, a Python loop of per-tensor kernels; `single-tensor` makes the same numbers with
    torch's foreach kernel (`optim.ADAM_KERNELS`), so the two should be equal bit for bit
    (`loop_identical`)."""
    torch.manual_seed(0)
    model = build_model(load_config(config).model, VOCABULARY)
    gradients = [[torch.randn_like(p) for p in model.parameters()] for _ in range(4)]
    kernels: list[AdamKernel | str] = [*AdamKernel, LOOP]
    copies = {k: [p.detach().clone() for p in model.parameters()] for k in kernels}
    optimizers = {
        k: Adam(
            copies[k],  # type: ignore[arg-type]  # plain tensors with .grad set: what Adam reads
            1e-3,
            1e-6,
            kernel=AdamKernel.SINGLE_TENSOR if k == LOOP else AdamKernel(k),
        )
        for k in kernels
    }
    optimizers[LOOP].group["foreach"] = False
    times: dict[AdamKernel | str, list[float]] = {k: [] for k in kernels}
    for step in range(steps):
        for kernel in kernels:
            for p, g in zip(copies[kernel], gradients[step % 4], strict=True):
                p.grad = g
            began = time.perf_counter()
            optimizers[kernel].step()
            times[kernel].append(time.perf_counter() - began)
    single = copies[AdamKernel.SINGLE_TENSOR]

    def largest_difference(kernel: AdamKernel | str) -> float:
        pairs = zip(single, copies[kernel], strict=True)
        return max((a - b).abs().max().item() for a, b in pairs)

    return {
        "parameters": sum(p.numel() for p in single),
        "tensors": len(single),
        **{
            f"{getattr(k, 'value', k)}_ms": round(1000 * statistics.median(times[k]), 3)
            for k in kernels
        },
        "max_abs_difference": largest_difference(AdamKernel.FUSED),
        "loop_identical": all(torch.equal(a, b) for a, b in zip(single, copies[LOOP], strict=True)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["full", "best"])
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    result = {
        "threads": torch.get_num_threads(),
        **{c: time_kernels(c, args.steps) for c in args.configs},
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
