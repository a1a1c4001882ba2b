"""Speed on this machine, each time beside its arithmetic floor.

    python benchmarks/bench.py [--config full] [--epochs 3] [--run RUN_DIR] [--set KEY=VALUE]

Prints one JSON object. Not a test: numbers depend on the machine and its load.
With --run, inference is timed on that trained run, and `POST /api/predict` of the demo server
is timed too (the real server on a loopback port); without it a freshly initialised model is used.
`shipped` times one instruction at a time through `blockmover.load()` with no argument: the
`best` weights inside the package, the model a user of the API gets. `cli.predict_one_seconds` is
a whole `blockmover predict --world docs/world.json --instruction ...` process with those weights.

The floor (issue 14) is the FLOPs of the real, unpadded tokens divided by the rate this machine
sustains on an LSTM-shaped fp32 product (32x512 @ 512x1024 `torch.mm`), measured in the same run
at the thread count in use; a `train.precision=bf16` run's training floor is at the bf16 rate of
the same product (`machine.gemm_gflops_bf16`). The rate is read several times spread over the
run (before the training, between the timed parts, at the end: `machine.gemm_readings_at`), each
reading kept (`machine.gemm_gflops_readings`, `machine.gemm_gflops_bf16_readings`) and the
floors taken at their median, so that one reading during a slow moment of a shared machine does
not move every floor ratio. `machine.model_name`, `machine.flags` (the CPU's vector and matrix
extensions the kernels can use, from /proc/cpuinfo) and `machine.cpu_capability` (the kernel
set torch dispatches to) say what the numbers were measured on. FLOPs are `torch.utils.flop_counter.FlopCounterMode`'s count plus
the LSTM's, computed from its shapes: FlopCounterMode has no formula for the oneDNN RNN op and
counts nothing for `nn.LSTM` on the CPU. Every op of these models is per instruction, so one
instruction of each (length, blocks) shape is counted and multiplied by how many share it.

The bench uses only the package's public functions, so the same file measures an older commit
(`PYTHONPATH=OLD/src python benchmarks/bench.py ...`): two versions compare only in readings
alternated on one machine (docs/speed.md).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import cast

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from blockmover.api import BlockMover, DictPredictor
from blockmover.checkpoint import read_metrics
from blockmover.config import Config, load_config
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import Batch, Example, Vocab, load_split, make_batch
from blockmover.errors import BlockmoverError
from blockmover.evaluate import load_runs
from blockmover.features import gold_references
from blockmover.losses import Criterion, annealing_schedule
from blockmover.model import build_model
from blockmover.predict import TrainedModel, predict
from blockmover.train import train

GEMM_SHAPE = (32, 512, 1024)  # m, k, n: a batch of 32 through an LSTM-sized weight
# CPU flags of the vector and matrix units torch's and oneDNN's kernels dispatch on (x86, then
# Arm); `machine.flags` lists those the machine has, in this order.
KERNEL_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "f16c",
    "avx_vnni",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
    "asimd",
    "sve",
    "sve2",
    "bf16",
)


def gemm_gflops(
    seconds: float = 0.3, repeats: int = 5, dtype: torch.dtype = torch.float32
) -> float:
    """The sustained `torch.mm` rate (GFLOP/s) of GEMM_SHAPE in `dtype` at the current thread
    count: the median of `repeats` timings of about `seconds` each, after a warm-up."""
    m, k, n = GEMM_SHAPE
    a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    out = torch.empty(m, n, dtype=dtype)
    flops = 2 * m * k * n
    began, calls = time.perf_counter(), 0
    while time.perf_counter() - began < 0.2:  # warm-up; sizes the timed loops
        torch.mm(a, b, out=out)
        calls += 1
    per_loop = max(1, int(calls * seconds / 0.2))
    rates = []
    for _ in range(repeats):
        began = time.perf_counter()
        for _ in range(per_loop):
            torch.mm(a, b, out=out)
        rates.append(flops * per_loop / (time.perf_counter() - began) / 1e9)
    return statistics.median(rates)


def machine_info(cpuinfo: str | None = None) -> dict:
    """The CPU's model name, the `KERNEL_FLAGS` it has, and torch's CPU capability (the kernel
    set it dispatches to, e.g. AVX2 or AVX512). `cpuinfo` is the text of /proc/cpuinfo (read
    when None); without one (macOS, Windows) the name is platform.processor()'s."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    name, flags = "", set[str]()
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key == "model name" and not name:
            name = value.strip()
        elif key in ("flags", "features") and not flags:  # x86 says flags, Arm features
            flags = set(value.split())
    capability = getattr(torch.backends.cpu, "get_cpu_capability", lambda: "unknown")()
    return {
        "model_name": name or platform.processor() or platform.machine() or "unknown",
        "flags": [flag for flag in KERNEL_FLAGS if flag in flags],
        "cpu_capability": capability,
    }


class GemmReadings:
    """The fp32 and bf16 GEMM rates read at several points of one bench run; the floors use
    the median of each, so one reading in a slow moment does not move them all."""

    def __init__(self, threads: int, read: Callable[..., float] | None = None) -> None:
        self.threads = threads
        self.read = read or gemm_gflops
        self.at: list[str] = []
        self.fp32: list[float] = []
        self.bf16: list[float] = []

    def take(self, at: str) -> None:
        """One reading of both rates, named by where in the run it was taken, at the run's
        thread count (a timed part may have changed it)."""
        if torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        self.at.append(at)
        self.fp32.append(round(self.read(), 1))
        self.bf16.append(round(self.read(dtype=torch.bfloat16), 1))

    @property
    def gflops(self) -> float:
        return round(statistics.median(self.fp32), 1)

    @property
    def gflops_bf16(self) -> float:
        return round(statistics.median(self.bf16), 1)

    def report(self) -> dict:
        """The medians under the keys the floors have always used, then every reading."""
        return {
            "gemm_gflops": self.gflops,
            "gemm_gflops_bf16": self.gflops_bf16,
            "gemm_gflops_readings": self.fp32,
            "gemm_gflops_bf16_readings": self.bf16,
            "gemm_readings_at": self.at,
        }


def lstm_flops(lstm: nn.LSTM, tokens: int, backward: bool) -> int:
    """The matrix FLOPs of `lstm` over `tokens` (batch x time steps): per token, layer and
    direction 2 * 4H * (I + H) forward (the input and recurrent products of the four gates);
    backward adds the gradients of both operands, twice that again (x3 in all)."""
    if lstm.proj_size:
        raise ValueError("lstm_flops does not count LSTMs with proj_size")
    hidden, directions = lstm.hidden_size, 2 if lstm.bidirectional else 1
    total = 0
    for layer in range(lstm.num_layers):
        inputs = lstm.input_size if layer == 0 else hidden * directions
        total += directions * 2 * 4 * hidden * (inputs + hidden)
    return total * tokens * (3 if backward else 1)


def count_flops(step: Callable[[], object], model: nn.Module, backward: bool) -> int:
    """FLOPs of `step()`: FlopCounterMode's count, with whatever it attributes to `model`'s
    nn.LSTM modules (nothing, on the CPU) replaced by `lstm_flops` of the shapes they ran."""
    lstms = {f"{type(model).__name__}.{name}": m for name, m in model.named_modules()}
    lstms = {name: m for name, m in lstms.items() if isinstance(m, nn.LSTM)}
    tokens: dict[str, int] = Counter()

    def hook(name: str) -> Callable[..., None]:
        def record(module: nn.LSTM, inputs: tuple[torch.Tensor, ...], output: object) -> None:
            shape = inputs[0].shape  # (B, T, I) batch first, else (T, B, I); (T, I) unbatched
            tokens[name] += shape[0] * shape[1] if len(shape) == 3 else shape[0]

        return record

    handles = [m.register_forward_hook(hook(name)) for name, m in lstms.items()]
    try:
        with FlopCounterMode(display=False) as counter:
            step()
    finally:
        for handle in handles:
            handle.remove()
    by_module = counter.get_flop_counts()
    counted = counter.get_total_flops()
    counted -= sum(sum(by_module.get(name, {}).values()) for name in lstms)
    return counted + sum(lstm_flops(lstms[name], n, backward) for name, n in tokens.items())


def shape_groups(batch: Batch) -> list[tuple[int, int]]:
    """(representative row, how many rows) for each distinct (length, real blocks) of a batch."""
    keys = zip(batch.lengths.tolist(), batch.block_mask.sum(-1).tolist(), strict=True)
    first: dict[tuple[int, int], int] = {}
    count: Counter[tuple[int, int]] = Counter()
    for row, key in enumerate(keys):
        first.setdefault(key, row)
        count[key] += 1
    return [(first[key], count[key]) for key in first]


def split_flops(model: nn.Module, batch: Batch, step: Callable[[Batch], object], backward: bool):
    """FLOPs of `step` over every instruction of `batch`, each at its own length (no padding)."""
    total = 0
    for row, count in shape_groups(batch):
        sub = batch.index(torch.tensor([row]))  # (1, its own length)
        total += count * count_flops(functools.partial(step, sub), model, backward)
    return total


def training_flops(cfg: Config, data_dir: str | None = None) -> int:
    """FLOPs of one epoch of `cfg` (forward and backward over train, then a forward over dev),
    on a freshly built model: arithmetic does not depend on the weights."""
    train_examples = load_split("train", data_dir)
    if cfg.train.synthetic > 0:
        from blockmover.probes import synthetic_examples

        # The config's grammar where it has one (an older checkout's configs have none).
        grammar = getattr(cfg.train, "synthetic_grammar", None)
        kwargs = {"grammar": grammar} if grammar is not None else {}
        train_examples = train_examples + synthetic_examples(
            train_examples, cfg.train.synthetic, **kwargs
        )
    vocab = Vocab.build([ex.instruction for ex in train_examples])
    model = build_model(cfg.model, len(vocab))
    criterion = Criterion(cfg.loss, model.sentence_dim)
    stage = annealing_schedule(cfg.loss, cfg.train.epochs)[0]
    generator = torch.Generator().manual_seed(0)

    def loss(batch: Batch) -> torch.Tensor:
        out = model(batch.words, batch.lengths, batch.world, batch.block_mask)
        gold = None
        if cfg.loss.reference_weight > 0:
            gold = gold_references(batch.world, batch.target, batch.source, batch.block_mask)
        target = batch.target / BLOCK_LENGTH
        return criterion(out, batch.source, target, stage, generator, gold)["total"]

    model.train()
    criterion.train()
    train_batch = make_batch(train_examples, vocab)
    flops = split_flops(
        cast(nn.Module, model), train_batch, lambda b: loss(b).backward(), backward=True
    )
    model.eval()
    criterion.eval()
    dev_batch = make_batch(load_split("dev", data_dir), vocab)
    with torch.no_grad():
        flops += split_flops(cast(nn.Module, model), dev_batch, loss, backward=False)
    return flops


def inference_flops(members: list[TrainedModel], batch: Batch) -> int:
    """FLOPs of every member's forward pass over `batch`, each instruction at its own length.

    Counted on the model's own convolutions, not the fused product a loaded model predicts
    with (`CnnAttention.fuse`, whose zero-padded kernels multiply 25% more): the floor stays
    the model's arithmetic, comparable across versions of the code."""
    total = 0
    with torch.no_grad():
        for m in members:
            m.model.eval()
            modules = cast(nn.Module, m.model).modules()
            fused = [(x, x.fused) for x in modules if getattr(x, "fused", None) is not None]
            for module, _ in fused:
                setattr(module, "fused", None)  # noqa: B010 (an older checkout has no `fused`)
            step = lambda b, m=m: m.model(b.words, b.lengths, b.world, b.block_mask)  # noqa: E731
            try:
                total += split_flops(cast(nn.Module, m.model), batch, step, backward=False)
            finally:
                for module, weights in fused:
                    setattr(module, "fused", weights)  # noqa: B010
    return total


def floor(flops: int, seconds: float, gflops: float) -> dict:
    """The floor of `flops` at `gflops` and how far `seconds` is above it."""
    floor_seconds = flops / (gflops * 1e9)
    return {
        "gflop": round(flops / 1e9, 1),
        "floor_seconds": round(floor_seconds, 4),
        "floor_ratio": round(seconds / floor_seconds, 2),
    }


def time_training(config: str, epochs: int, overrides: list[str]) -> dict:
    cfg = load_config(config, [*overrides, f"train.epochs={epochs}"])
    with tempfile.TemporaryDirectory() as out:
        began = time.perf_counter()
        train(cfg, out, progress=False)
        total = time.perf_counter() - began
        rows = read_metrics(Path(out))
    seconds = [r["seconds"] for r in rows]
    return {
        "config": config,
        "epochs": epochs,
        "seconds_per_epoch_median": round(statistics.median(seconds), 3),
        "seconds_per_epoch": seconds,
        "total_seconds_with_data_loading": round(total, 2),
    }


def time_inference(members: list[TrainedModel], examples: list[Example], batch: Batch) -> dict:
    """The test split batched (`batch`, made from `examples`), then 100 of it one at a time."""
    predict(members, batch)  # warm up
    runs = []
    for _ in range(5):
        began = time.perf_counter()
        predict(members, batch)
        runs.append(time.perf_counter() - began)
    one_at_a_time = seconds_one_at_a_time(BlockMover(members), examples[:100])
    return {
        "test_instructions": len(examples),
        "batched_seconds_for_test_split": round(min(runs), 4),
        "batched_instructions_per_second": round(len(examples) / min(runs)),
        "one_at_a_time_ms": round(1000 * one_at_a_time, 2),
        "one_at_a_time_instructions_per_second": round(1 / one_at_a_time),
    }


def seconds_one_at_a_time(mover: BlockMover, examples: list[Example], passes: int = 3) -> float:
    """Seconds of one `mover.predict(world, instruction)`, one instruction after another: the
    median over `passes` passes through `examples` of each pass's mean, so that one pass in a
    slow moment of a shared machine does not set the figure."""
    means = []
    for _ in range(passes):
        began = time.perf_counter()
        for ex in examples:
            mover.predict(ex.world.tolist(), ex.instruction)
        means.append((time.perf_counter() - began) / len(examples))
    return statistics.median(means)


def time_shipped(examples: list[Example]) -> dict:
    """The path a user of the API takes: `blockmover.load()` with no argument (the `best`
    weights shipped in the package), one instruction at a time (100 of `examples`)."""
    from blockmover.api import load

    mover = load()
    examples = examples[:100]
    seconds_one_at_a_time(mover, examples[:10], passes=1)  # warm up
    one_at_a_time = seconds_one_at_a_time(mover, examples)
    return {
        "config": mover.members[0].config.name,
        "one_at_a_time_ms": round(1000 * one_at_a_time, 2),
        "one_at_a_time_instructions_per_second": round(1 / one_at_a_time),
    }


def time_server(members: list[TrainedModel], example: Example) -> dict:
    """`POST /api/predict` of `example` against the real server (uvicorn on a free loopback port,
    in a thread of this process) over one kept-alive HTTP connection, as a browser page sends its requests;
    and through Starlette's TestClient, which starts a thread and an event loop for every
    request (the harness's own cost, about 4 ms here: the number issue 14's baseline used)."""
    import http.client
    import socket
    import threading

    import uvicorn
    from fastapi.testclient import TestClient

    from blockmover.serve import create_app

    app = create_app(DictPredictor(BlockMover(members)))
    body = {"world": example.world.tolist(), "instruction": example.instruction}
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.01)
    connection = http.client.HTTPConnection("127.0.0.1", port)
    payload, headers = json.dumps(body), {"Content-Type": "application/json"}

    def over_http() -> None:
        connection.request("POST", "/api/predict", payload, headers)
        answer = connection.getresponse()
        answer.read()
        assert answer.status == 200, answer.status

    client = TestClient(app, base_url="http://localhost")

    def through_testclient() -> None:
        assert client.post("/api/predict", json=body).status_code == 200

    try:
        served, harness = _latencies(over_http), _latencies(through_testclient)
    finally:
        connection.close()
        server.should_exit = True
        thread.join()
    return {
        "serve_predict_ms_median": round(1000 * statistics.median(served), 2),
        "serve_predict_ms_max": round(1000 * max(served), 2),
        "serve_testclient_ms_median": round(1000 * statistics.median(harness), 2),
    }


def _latencies(call: Callable[[], None], repeats: int = 50) -> list[float]:
    """Seconds of each of `repeats` calls, after one warm-up call."""
    call()
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        call()
        times.append(time.perf_counter() - began)
    return times


def _wall(command: list[str], repeats: int) -> float:
    """Median wall seconds of running `command` to its end."""
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def time_startup(config: str, overrides: list[str], repeats: int) -> dict:
    """`import torch` alone, and a fresh `blockmover train` process's launch to its first epoch:
    the first epoch began its `seconds` before metrics.jsonl was written."""
    code = "import time; t = time.perf_counter(); import torch; print(time.perf_counter() - t)"
    imports = []
    for _ in range(repeats):
        done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
        imports.append(float(done.stdout))
    to_first = []
    sets = [arg for kv in [*overrides, "train.epochs=1"] for arg in ("--set", kv)]
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            command = [sys.executable, "-m", "blockmover.cli", "train", "--config", config]
            command += ["--out", str(out), "--quiet", *sets]
            launched = time.time()
            subprocess.run(command, check=True, capture_output=True)
            written = (out / "metrics.jsonl").stat().st_mtime
            epoch_seconds = read_metrics(out)[0]["seconds"]
            to_first.append(written - epoch_seconds - launched)
    return {
        "import_torch_seconds": round(statistics.median(imports), 3),
        "seconds_to_first_epoch": round(statistics.median(to_first), 3),
    }


WORLD = Path(__file__).resolve().parents[1] / "docs" / "world.json"


def time_cli(repeats: int) -> dict:
    """`blockmover --help`, and `blockmover predict` of one instruction with the shipped weights:
    a process from launch to its answer (import, load, predict)."""
    script = Path(sys.executable).with_name("blockmover")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "blockmover.cli"]
    timings = {"help_seconds": round(_wall([*command, "--help"], repeats), 3)}
    predict = [*command, "predict", "--world", str(WORLD), "--instruction", "move the left block"]
    with contextlib.suppress(subprocess.CalledProcessError):  # an older checkout ships none
        timings["predict_one_seconds"] = round(_wall(predict, repeats), 3)
    return timings


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="full")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument(
        "--run", default=None, help="a trained run folder for the inference timings"
    )
    parser.add_argument("--skip-training", action="store_true")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="a config override"
    )
    parser.add_argument("--repeats", type=int, default=3, help="runs of each start-up timing")
    args = parser.parse_args(argv)
    threads = load_config(args.config, args.overrides).train.threads
    if threads > 0:  # what `train` will run at: the rate is measured there
        torch.set_num_threads(threads)
    report: dict = {"torch": torch.__version__, "threads": torch.get_num_threads()}
    report["machine"] = machine_info()  # its GEMM rates are added at the end
    rates = GemmReadings(report["threads"])
    rates.take("start")
    training_work = None
    if not args.skip_training:
        report["training"] = time_training(args.config, args.epochs, args.overrides)
        rates.take("after training")
        cfg = load_config(args.config, [*args.overrides, f"train.epochs={args.epochs}"])
        # A bf16 run's floor is at the bf16 rate (an older checkout has no train.precision).
        precision = str(getattr(cfg.train, "precision", "fp32"))
        report["training"]["precision"] = precision
        training_work = training_flops(cfg)
    if args.run:
        members = load_runs([args.run])
    else:
        cfg = load_config(args.config, args.overrides)
        vocab = Vocab.build([ex.instruction for ex in load_split("train")])
        model = build_model(cfg.model, len(vocab)).eval()
        members = [TrainedModel(Path(), cfg, vocab, model, -1)]
    test = load_split("test")  # loaded and batched once for every timing below
    test_batch = make_batch(test, members[0].vocab)
    report["inference"] = time_inference(members, test, test_batch)
    inference_work = inference_flops(members, test_batch)
    try:
        report["shipped"] = time_shipped(test)
    except BlockmoverError as err:  # an older checkout may ship no weights
        report["shipped"] = f"skipped: {err}"
    try:
        report["serve"] = time_server(members, test[0])
    except (
        ImportError,
        RuntimeError,
    ) as err:  # starlette's test client raises RuntimeError without httpx
        report["serve"] = f"skipped (install the test extras for it): {err}"
    rates.take("after inference")
    report["startup"] = time_startup(args.config, args.overrides, args.repeats)
    report["cli"] = time_cli(args.repeats)
    rates.take("end")
    report["machine"].update(rates.report())
    if training_work is not None:  # the floors at the medians of the readings
        seconds = report["training"]["seconds_per_epoch_median"]
        bf16 = report["training"]["precision"] == "bf16"
        rate = rates.gflops_bf16 if bf16 else rates.gflops
        report["training"].update(floor(training_work, seconds, rate))
    seconds = report["inference"]["batched_seconds_for_test_split"]
    report["inference"].update(floor(inference_work, seconds, rates.gflops))
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
