"""The training step's heaviest kernels in float32 and under bf16 autocast (`train.precision`),
alternated in one process: a matrix product's rate, and the forward and backward of `best`'s
CNN attention convolutions and of its LSTM, at a batch of the training's size.

    python benchmarks/bf16_kernels.py [--config best] [--repeats 30] [--words 24]

Says whether bf16 hardware (AVX512-BF16, AMX) speeds up what an epoch spends, apart from the
epoch's other work and this machine's drift between runs. Prints one JSON object: the GEMM
rates in GFLOP/s (`bench.gemm_gflops`, the rate bench.py reports) and, per precision, each kernel's forward and backward
in milliseconds (the median of `--repeats`, the least of three rounds alternated with the other
precision). Not a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from typing import cast

import torch
from bench import gemm_gflops  # the GEMM rate bench.py reports

from blockmover.config import Precision, load_config
from blockmover.model import build_model
from blockmover.model.attention import CnnAttention
from blockmover.train import PRECISIONS  # the training step's own autocast contexts

VOCABULARY = 900  # about the train vocabulary's size
BATCH = 32  # `train.batch_size`
CPU = torch.device("cpu")


def median_ms(step: Callable[[], torch.Tensor], precision: Precision, repeats: int) -> float:
    """Median milliseconds of `step`'s forward under `precision` and its backward."""
    times = []
    for _ in range(repeats + 3):  # three to warm up
        began = time.perf_counter()
        with PRECISIONS[precision](CPU):
            out = step()
        out.float().sum().backward()
        times.append(time.perf_counter() - began)
    return statistics.median(times[3:]) * 1e3


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="best")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--words", type=int, default=24, help="words a sentence")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    model = cast(torch.nn.Module, build_model(load_config(args.config).model, VOCABULARY))
    attention = next(m for m in model.modules() if isinstance(m, CnnAttention))
    lstm = next(m for m in model.modules() if isinstance(m, torch.nn.LSTM))
    hidden = torch.randn(BATCH, args.words, lstm.hidden_size, requires_grad=True)
    embedded = torch.randn(BATCH, args.words, lstm.input_size, requires_grad=True)
    mask = torch.ones(BATCH, args.words, dtype=torch.bool)
    kernels: dict[str, Callable[[], torch.Tensor]] = {
        "cnn_attention": lambda: attention.contexts(hidden, mask),
        "lstm": lambda: lstm(embedded)[0],
    }
    report: dict = {"threads": torch.get_num_threads(), "batch": BATCH, "words": args.words}
    report["gemm_gflops"] = {
        Precision.FP32.value: round(gemm_gflops(dtype=torch.float32), 1),
        Precision.BF16.value: round(gemm_gflops(dtype=torch.bfloat16), 1),
    }
    for name, step in kernels.items():
        readings: dict[Precision, list[float]] = {p: [] for p in PRECISIONS}
        for _ in range(3):  # alternated, three rounds
            for precision in PRECISIONS:
                readings[precision].append(median_ms(step, precision, args.repeats))
        report[f"{name}_ms"] = {p.value: round(min(r), 2) for p, r in readings.items()}
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
