"""Speed on this machine: training seconds per epoch, inference instructions per second.

    python benchmarks/bench.py [--config full] [--epochs 3] [--run RUN_DIR]

Prints one JSON object. Not a test: numbers depend on the machine and its load.
With --run, inference is timed on that trained run, and `POST /api/predict` of the demo server
is timed too; without it a freshly initialised model is used.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch

from blockmover.api import BlockMover, DictPredictor
from blockmover.checkpoint import read_metrics
from blockmover.config import load_config
from blockmover.data import Vocab, load_split, make_batch
from blockmover.evaluate import load_runs
from blockmover.model import build_model
from blockmover.predict import TrainedModel, predict
from blockmover.train import train


def time_training(config: str, epochs: int) -> dict:
    cfg = load_config(config, [f"train.epochs={epochs}"])
    with tempfile.TemporaryDirectory() as out:
        began = time.perf_counter()
        train(cfg, out, progress=False)
        total = time.perf_counter() - began
        rows = read_metrics(out)
    seconds = [r["seconds"] for r in rows]
    return {
        "config": config,
        "epochs": epochs,
        "seconds_per_epoch_median": round(statistics.median(seconds), 3),
        "seconds_per_epoch": seconds,
        "total_seconds_with_data_loading": round(total, 2),
    }


def time_inference(members: list[TrainedModel]) -> dict:
    examples = load_split("test")
    batch = make_batch(examples, members[0].vocab)
    predict(members, batch)  # warm up
    runs = []
    for _ in range(5):
        began = time.perf_counter()
        predict(members, batch)
        runs.append(time.perf_counter() - began)
    mover = BlockMover(members)
    single = examples[:100]
    began = time.perf_counter()
    for ex in single:
        mover.predict(ex.world.tolist(), ex.instruction)
    one_at_a_time = (time.perf_counter() - began) / len(single)
    return {
        "test_instructions": len(examples),
        "batched_seconds_for_test_split": round(min(runs), 4),
        "batched_instructions_per_second": round(len(examples) / min(runs)),
        "one_at_a_time_ms": round(1000 * one_at_a_time, 2),
        "one_at_a_time_instructions_per_second": round(1 / one_at_a_time),
    }


def time_server(members: list[TrainedModel]) -> dict:
    from fastapi.testclient import TestClient

    from blockmover.serve import create_app

    example = load_split("test")[0]
    client = TestClient(create_app(DictPredictor(BlockMover(members))), base_url="http://localhost")
    body = {"world": example.world.tolist(), "instruction": example.instruction}
    client.post("/api/predict", json=body)
    times = []
    for _ in range(50):
        began = time.perf_counter()
        assert client.post("/api/predict", json=body).status_code == 200
        times.append(time.perf_counter() - began)
    return {
        "serve_predict_ms_median": round(1000 * statistics.median(times), 2),
        "serve_predict_ms_max": round(1000 * max(times), 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="full")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument(
        "--run", default=None, help="a trained run folder for the inference timings"
    )
    parser.add_argument("--skip-training", action="store_true")
    args = parser.parse_args()
    report = {"torch": torch.__version__, "threads": torch.get_num_threads()}
    if not args.skip_training:
        report["training"] = time_training(args.config, args.epochs)
    if args.run:
        members = load_runs([args.run])
    else:
        cfg = load_config(args.config)
        vocab = Vocab.build([ex.instruction for ex in load_split("train")])
        model = build_model(cfg.model, len(vocab)).eval()
        members = [TrainedModel(None, cfg, vocab, model, -1)]
    report["inference"] = time_inference(members)
    try:
        report["serve"] = time_server(members)
    except (
        ImportError,
        RuntimeError,
    ) as err:  # starlette's test client raises RuntimeError without httpx
        report["serve"] = f"skipped (install the test extras for it): {err}"
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
