"""Where one training epoch's time goes, each part beside the epoch's arithmetic floor (issue 14).

    python benchmarks/epoch_profile.py [--config full] [--set KEY=VALUE ...]

Trains two epochs into a temporary folder and profiles the second (`torch.profiler`, from the end
of epoch 0 to the end of epoch 1: the training pass, the dev pass and the epoch's checkpoint
writes). Its wall time is split into the convolutions (forward and backward), the LSTM (forward
and backward), the dropout masks (`bernoulli_`), the Adam steps, and everything else (the other
kernels and the Python around them). Each part is also given as a fraction of the floor that
`bench.py` uses (the epoch's FLOPs of the real, unpadded tokens at this machine's measured
`torch.mm` rate): the epoch can come no closer to the floor than the sum of the parts it cannot
shed. Prints one JSON object. Not a test; the profiler adds a few percent.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from typing import Any

import torch
from bench import gemm_gflops, training_flops  # the floor bench.py reports
from torch.profiler import ProfilerActivity, profile, record_function

from blockmover import optim
from blockmover.config import load_config
from blockmover.train import train

PARTS = {
    "convolutions": (
        "aten::mkldnn_convolution",
        "aten::convolution_backward",
        "aten::_slow_conv2d_forward",
        "aten::_slow_conv2d_backward",
    ),
    "lstm": ("aten::mkldnn_rnn_layer", "aten::mkldnn_rnn_layer_backward"),
    "dropout_masks": ("aten::bernoulli_",),
}
ADAM = "blockmover.optim.Adam.step"


def profiled_epoch(config: str, overrides: list[str]) -> tuple[float, dict[str, float]]:
    """Wall seconds of epoch 1 and the seconds of each part in it."""
    cfg = load_config(config, [*overrides, "train.epochs=2"])
    step = optim.Adam.step

    def labelled_step(self: optim.Adam) -> None:
        with record_function(ADAM):
            step(self)

    profiler = profile(activities=[ProfilerActivity.CPU])
    began = 0.0

    def on_epoch(row: dict[str, Any]) -> None:
        nonlocal began
        if row["epoch"] == 0:
            profiler.start()
            began = time.perf_counter()
        else:
            profiler.stop()

    optim.Adam.step = labelled_step  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as out:
            train(cfg, out, progress=False, on_epoch=on_epoch)
            wall = time.perf_counter() - began
    finally:
        optim.Adam.step = step  # type: ignore[method-assign]
    events = profiler.key_averages()
    seconds = {
        part: sum(e.self_cpu_time_total for e in events if e.key in names) / 1e6
        for part, names in PARTS.items()
    }
    seconds["adam"] = sum(e.cpu_time_total for e in events if e.key == ADAM) / 1e6
    seconds["everything_else"] = wall - sum(seconds.values())
    return wall, seconds


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="full")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="a config override"
    )
    args = parser.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    gflops = gemm_gflops()
    floor_seconds = training_flops(cfg) / (gflops * 1e9)
    wall, seconds = profiled_epoch(args.config, args.overrides)
    report = {
        "config": args.config,
        "threads": torch.get_num_threads(),
        "gemm_gflops": round(gflops, 1),
        "floor_seconds": round(floor_seconds, 3),
        "epoch_seconds": round(wall, 3),
        "epoch_floor_ratio": round(wall / floor_seconds, 2),
        "parts_seconds": {k: round(v, 3) for k, v in seconds.items()},
        "parts_floor_ratio": {k: round(v / floor_seconds, 2) for k, v in seconds.items()},
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
