"""`best`'s model, forward and backward, as PyTorch runs it (eager) and compiled by
`torch.compile` (TorchInductor's C++ code for the CPU), alternated in one process.

    python benchmarks/compiled_model.py [--config best] [--repeats 20] [--words 24]

Says whether compiling the model would shorten a training step, and what the compiler costs
first. A training batch is 32 sentences read as given and mirrored in one pass, so the model
reads 64 rows (`output.forward`); the world has 20 blocks. Dynamo does not trace the LSTM (a
graph break), so what is compiled is the model around it. Batches here differ in sentence
length from one to the next (`data.length_bucketed_batches`), so the compiled model is also
called at `--lengths` other lengths, and the first call's seconds at each are reported: a
length the compiler has not seen compiles again. Prints one JSON object: the first call's
seconds, each length's first-call seconds, and the median milliseconds of a forward and
backward at `--words` words for each side (the least of three rounds, alternated). Not a test:
the shipped configs never compile.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import cast

import torch

from blockmover.config import load_config
from blockmover.model import build_model

VOCABULARY = 900  # about the train vocabulary's size
ROWS = 64  # `train.batch_size` 32, read as given and mirrored in one pass
BLOCKS = 20


def inputs(words: int) -> tuple[torch.Tensor, ...]:
    """A batch of `ROWS` sentences of `words` words in worlds of `BLOCKS` blocks."""
    generator = torch.Generator().manual_seed(words)
    ids = torch.randint(1, VOCABULARY, (ROWS, words), generator=generator)  # (B, L)
    lengths = torch.full((ROWS,), words)  # (B,)
    world = torch.rand(ROWS, BLOCKS, 3, generator=generator)  # (B, N, 3)
    mask = torch.ones(ROWS, BLOCKS, dtype=torch.bool)  # (B, N)
    return ids, lengths, world, mask


def step(model: torch.nn.Module, batch: tuple[torch.Tensor, ...]) -> float:
    """Seconds of one forward and backward (the sum of the model's outputs as the loss)."""
    began = time.perf_counter()
    out = model(*batch)
    loss = sum(
        value.float().sum()
        for value in (
            out.source_logits,
            out.reference_logits,
            out.offset_mean,
            out.axis_reference_logits,
        )
        if value is not None
    )
    cast(torch.Tensor, loss).backward()
    return time.perf_counter() - began


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="best")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--words", type=int, default=24, help="words a sentence")
    parser.add_argument(
        "--lengths", type=int, nargs="*", default=[17, 30], help="other sentence lengths"
    )
    args = parser.parse_args(argv)
    cfg = load_config(args.config).model
    models = {}
    for side in ("eager", "compiled"):
        torch.manual_seed(0)  # the same weights on both sides
        models[side] = cast(torch.nn.Module, build_model(cfg, VOCABULARY)).train()
    models["compiled"].compile(dynamic=None)  # the default: shapes dynamic once they vary
    batch = inputs(args.words)
    report: dict = {"threads": torch.get_num_threads(), "rows": ROWS, "words": args.words}
    report["compiled_first_call_s"] = round(step(models["compiled"], batch), 1)
    report["compiled_first_call_at_length_s"] = {
        length: round(step(models["compiled"], inputs(length)), 1) for length in args.lengths
    }
    readings: dict[str, list[float]] = {side: [] for side in models}
    for _ in range(3):  # alternated, three rounds
        for side, model in models.items():
            times = [step(model, batch) for _ in range(args.repeats + 3)][3:]  # three to warm up
            readings[side].append(statistics.median(times) * 1e3)
    report["forward_backward_ms"] = {side: round(min(r), 1) for side, r in readings.items()}
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
