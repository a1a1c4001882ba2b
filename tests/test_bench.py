"""The benchmark's arithmetic floor: its FLOP counts, and the keys its JSON promises (issue 14).

No timing is asserted here: speed lives in the benchmark's output.
"""

from __future__ import annotations

import importlib.util
import statistics
import sys

import pytest
import torch
from conftest import REPO
from torch import nn
from torch.utils.flop_counter import FlopCounterMode
from toys import TINY, toy_batch

spec = importlib.util.spec_from_file_location("bench", REPO / "benchmarks" / "bench.py")
assert spec is not None and spec.loader is not None
bench = importlib.util.module_from_spec(spec)
sys.modules["bench"] = bench
spec.loader.exec_module(bench)


def unrolled_lstm_flops(lstm: nn.LSTM, x: torch.Tensor) -> int:
    """FlopCounterMode's count of the same LSTM written as explicit products, step by step
    (one layer, batch first): the independent reference for `lstm_flops`."""
    batch, steps, _ = x.shape
    h = c = torch.zeros(batch, lstm.hidden_size)
    with FlopCounterMode(display=False) as counter:
        for t in range(steps):
            w_ih, w_hh = lstm.weight_ih_l0, lstm.weight_hh_l0
            assert isinstance(w_ih, torch.Tensor) and isinstance(w_hh, torch.Tensor)
            gates = x[:, t] @ w_ih.T + h @ w_hh.T
            i, f, g, o = gates.chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
    return counter.get_total_flops()


def test_lstm_flops_match_the_products_of_an_unrolled_lstm():
    lstm = nn.LSTM(6, 10, batch_first=True)
    x = torch.randn(3, 7, 6)
    assert bench.lstm_flops(lstm, 3 * 7, backward=False) == unrolled_lstm_flops(lstm, x)
    assert bench.lstm_flops(lstm, 21, backward=True) == 3 * unrolled_lstm_flops(lstm, x)


def test_lstm_flops_of_stacked_and_bidirectional_layers():
    lstm = nn.LSTM(6, 10, num_layers=2, bidirectional=True)
    per_token = 2 * (2 * 4 * 10 * (6 + 10)) + 2 * (2 * 4 * 10 * (20 + 10))
    assert bench.lstm_flops(lstm, 5, backward=False) == 5 * per_token


class Tagger(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lstm = nn.LSTM(4, 8, batch_first=True)
        self.out = nn.Linear(8, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.lstm(x)[0])


@pytest.mark.parametrize("backward", [False, True])
def test_count_flops_adds_the_lstm_to_what_the_counter_sees(backward):
    model, x = Tagger(), torch.randn(2, 5, 4, requires_grad=True)

    def step() -> None:
        y = model(x)
        if backward:
            y.sum().backward()

    linear = 2 * 2 * 5 * 8 * 3 * (3 if backward else 1)  # forward, and both gradients
    expected = linear + bench.lstm_flops(model.lstm, 2 * 5, backward)
    assert bench.count_flops(step, model, backward) == expected


def test_split_flops_counts_each_instruction_at_its_own_length():
    """One instruction per (length, blocks) shape, times its count, is the sum over all
    instructions run one by one without padding."""
    from blockmover.model import build_model

    vocab, batch = toy_batch(size=6)
    groups = bench.shape_groups(batch)
    assert sum(count for _, count in groups) == 6
    assert len(groups) < 6  # some instructions share a length, or the test shows nothing
    cfg = bench.load_config("full", TINY)
    model = build_model(cfg.model, len(vocab)).eval()

    def step(b):
        return model(b.words, b.lengths, b.world, b.block_mask)

    one_by_one = sum(
        bench.count_flops(lambda r=r: step(batch.index(torch.tensor([r]))), model, False)
        for r in range(6)
    )
    with torch.no_grad():
        assert bench.split_flops(model, batch, step, backward=False) == one_by_one
    padded = bench.count_flops(lambda: step(batch), model, False)
    assert one_by_one < padded  # the padded batch runs more


XEON = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512bw avx512_bf16 amx_tile amx_bf16 ht
processor\t: 1
model name\t: ignored: the first processor names the machine
flags\t\t: fpu
"""
ARM = """processor\t: 0
BogoMIPS\t: 50.00
Features\t: fp asimd evtstrm sve bf16 cpuid
"""


def test_machine_info_names_the_cpu_and_the_kernel_flags_it_has():
    info = bench.machine_info(XEON)
    assert info["model_name"] == "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz"
    # in KERNEL_FLAGS' order, only the ones kernels use, from the first processor
    assert info["flags"] == [
        "sse4_2",
        "avx",
        "avx2",
        "fma",
        "avx512f",
        "avx512bw",
        "avx512_bf16",
        "amx_tile",
        "amx_bf16",
    ]
    assert info["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    arm = bench.machine_info(ARM)
    assert arm["flags"] == ["asimd", "sve", "bf16"] and arm["model_name"]  # platform's name
    here = bench.machine_info()  # this machine's /proc/cpuinfo, or none
    assert set(here) == {"model_name", "flags", "cpu_capability"} and here["model_name"]


def test_gemm_readings_keep_every_reading_and_give_the_floors_their_median():
    values = iter([100.0, 10.0, 80.0, 8.0, 300.0, 30.0])  # fp32, bf16, fp32, bf16, ...
    torch_threads = torch.get_num_threads()
    rates = bench.GemmReadings(torch_threads, read=lambda **kwargs: next(values))
    for at in ("start", "after training", "end"):
        rates.take(at)
    assert rates.report() == {
        "gemm_gflops": 100.0,
        "gemm_gflops_bf16": 10.0,
        "gemm_gflops_readings": [100.0, 80.0, 300.0],
        "gemm_gflops_bf16_readings": [10.0, 8.0, 30.0],
        "gemm_readings_at": ["start", "after training", "end"],
    }
    assert bench.floor(int(200e9), 4.0, rates.gflops)["floor_seconds"] == 2.0


def test_a_gemm_reading_is_taken_at_the_runs_thread_count():
    threads = torch.get_num_threads()
    seen = []
    rates = bench.GemmReadings(1, read=lambda **kwargs: seen.append(torch.get_num_threads()) or 1.0)
    try:
        rates.take("start")
    finally:
        torch.set_num_threads(threads)
    assert seen == [1, 1]


@pytest.mark.slow
def test_bench_json_has_the_keys_of_issue_14(data_dir, monkeypatch, capsys):
    monkeypatch.setenv("BLOCKMOVER_DATA", str(data_dir))
    sets = [arg for kv in [*TINY, "train.threads=1"] for arg in ("--set", kv)]
    report = bench.main(["--epochs", "1", "--repeats", "1", *sets])
    keys = {
        "machine": ["gemm_gflops", "gemm_gflops_bf16"],
        "training": ["seconds_per_epoch_median", "gflop", "floor_seconds", "floor_ratio"],
        "inference": [
            "batched_seconds_for_test_split",
            "one_at_a_time_ms",
            "gflop",
            "floor_seconds",
            "floor_ratio",
        ],
        "shipped": ["one_at_a_time_ms"],
        "serve": ["serve_predict_ms_median", "serve_testclient_ms_median"],
        "startup": ["import_torch_seconds", "seconds_to_first_epoch"],
        "cli": ["help_seconds", "predict_one_seconds"],
    }
    for section, names in keys.items():
        for name in names:
            assert report[section][name] > 0, (section, name)
    assert report["threads"] == 1
    machine = report["machine"]
    assert len(machine["gemm_gflops_readings"]) == len(machine["gemm_readings_at"]) >= 3
    # The median of the readings to one decimal (an even count's median of 28.9 and 29.0 is
    # 28.95, which rounds to 28.9: a bound of 0.05 around it failed by float rounding).
    assert machine["gemm_gflops"] == round(statistics.median(machine["gemm_gflops_readings"]), 1)
    assert machine["model_name"] and isinstance(machine["flags"], list)
    ratio = report["training"]["seconds_per_epoch_median"] / report["training"]["floor_seconds"]
    assert report["training"]["floor_ratio"] == pytest.approx(ratio, rel=0.01)
    # Two timings, not compared: `blockmover train` now imports torch with the collector off
    # (cli.heavy_imports), so its launch to first epoch can beat a plain `import torch`.
    assert report["startup"]["seconds_to_first_epoch"] > 0
    assert report["startup"]["import_torch_seconds"] > 0
    assert '"floor_ratio"' in capsys.readouterr().out
