"""`train.precision` (issue 14): the bfloat16 forward pass of a training step, each precision
through its registry entry; float32 stays the exact arithmetic of before."""

from __future__ import annotations

import json

import pytest
import torch
from toys import TINY, forward, tiny_config, toy_batch

from blockmover.checkpoint import BEST, load_weights
from blockmover.config import Precision
from blockmover.errors import TrainingError
from blockmover.model import build_model
from blockmover.train import PRECISIONS, precision_supported, train

CPU = torch.device("cpu")
BF16_HERE = precision_supported(Precision.BF16, CPU)
needs_bf16 = pytest.mark.skipif(
    not BF16_HERE, reason="this CPU has no bfloat16 LSTM kernels (AVX512-BF16 or AMX)"
)


@pytest.mark.parametrize(
    "precision",
    [pytest.param(p, marks=needs_bf16 if p == Precision.BF16 else ()) for p in PRECISIONS],
)
@pytest.mark.parametrize("name", ["full", "last-hidden", "dual", "non-joint", "bisk-rnn"])
def test_each_precision_runs_every_model_family_in_its_arithmetic(
    precision: Precision, name: str
) -> None:
    vocab, batch = toy_batch()
    torch.manual_seed(0)
    model = build_model(tiny_config(name).model, len(vocab)).eval()
    with torch.no_grad():
        exact = forward(model, batch)
        with PRECISIONS[precision](CPU):
            out = forward(model, batch)
    field = "source_logits" if out.source_logits is not None else "source_position"
    low, back = getattr(out, field), getattr(out.float(), field)  # (B, N) or (B, 3)
    assert back.dtype == torch.float32 and out.float().block_positions.dtype == torch.float32
    if precision == Precision.FP32:
        assert low.dtype == torch.float32
        torch.testing.assert_close(low, getattr(exact, field), rtol=0, atol=0)  # bit for bit
    else:
        torch.testing.assert_close(back, getattr(exact, field), rtol=0.05, atol=0.1)
        assert not torch.equal(back, getattr(exact, field))  # it did compute in bfloat16


@pytest.mark.skipif(BF16_HERE, reason="this CPU has bfloat16 LSTM kernels")
def test_bf16_on_a_cpu_without_its_kernels_is_a_clear_error(tmp_path, data_dir) -> None:
    cfg = tiny_config("full", ["train.precision=bf16"])
    with pytest.raises(TrainingError, match="train.precision=fp32"):
        train(cfg, tmp_path / "run", data_dir)
    assert not (tmp_path / "run").exists()  # nothing written, no empty folder left


@needs_bf16
@pytest.mark.slow
def test_a_bf16_run_trains_keeps_float32_weights_and_is_its_own_arithmetic(
    tmp_path, data_dir
) -> None:
    settings = [*TINY, "train.epochs=2", "train.batch_size=256", "train.threads=1"]
    runs = {}
    for precision in PRECISIONS:
        out = tmp_path / str(precision)
        train(tiny_config("full", [*settings, f"train.precision={precision}"]), out, data_dir)
        lines = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
        runs[precision] = [line["train_loss"] for line in lines if "train_loss" in line]
        weights, _ = load_weights(out / BEST)
        assert all(t.dtype == torch.float32 for t in weights.values())
    fp32, bf16 = runs[Precision.FP32], runs[Precision.BF16]
    assert len(fp32) == len(bf16) == 2 and all(map(torch.isfinite, torch.tensor(bf16)))
    assert fp32 != bf16  # another arithmetic, another run
    assert bf16[1] < bf16[0]  # and it learns
