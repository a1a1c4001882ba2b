"""The command line end to end on the real data with a tiny model, scored independently."""

from __future__ import annotations

import gzip
import json
import math
import shutil
import statistics
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.torch import save_file
from toys import TINY
from typer.testing import CliRunner

from blockmover.checkpoint import BEST, load_weights
from blockmover.cli import app
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import load_split, make_batch
from blockmover.predict import load_run, run_model

runner = CliRunner()
TINY_SET = [
    arg for kv in [*TINY, "train.epochs=2", "train.batch_size=128"] for arg in ("--set", kv)
]


def _run(*args: str) -> str:
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.stdout


def independent_scores(data_dir, predictions: list[dict]) -> dict[str, float]:
    """Score predictions from the raw scene file, sharing no code with blockmover."""
    truth = {}
    with gzip.open(data_dir / "testset_blank.json.gz", "rt") as handle:
        for line in handle:
            scene = json.loads(line)
            for move in scene["notes"]:
                before, after = scene["states"][move["start"]], scene["states"][move["finish"]]
                moved = [math.dist(a, b) for a, b in zip(before, after, strict=True)]
                source = moved.index(max(moved))
                for note in range(len(move["notes"])):
                    truth[(scene["filename"], move["start"], note)] = (
                        before,
                        source,
                        after[source],
                    )
    assert len(truth) == len(predictions) == 720
    correct, source_err, target_err = [], [], []
    for p in predictions:
        before, source, target = truth[(p["scene"], p["start"], p["note"])]
        correct.append(p["source"] == source)
        source_err.append(math.dist(before[p["source"]], before[source]) / 0.1524)
        target_err.append(math.dist(p["target"], target) / 0.1524)
    return {
        "source_acc": sum(correct) / len(correct),
        "source_mean": statistics.mean(source_err),
        "source_median": statistics.median(source_err),
        "target_mean": statistics.mean(target_err),
        "target_median": statistics.median(target_err),
    }


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, data_dir):
    run = tmp_path_factory.mktemp("runs") / "tiny"
    _run(
        "train",
        "--config",
        "full",
        "--seed",
        "0",
        "--out",
        str(run),
        "--data-dir",
        str(data_dir),
        "--quiet",
        *TINY_SET,
    )
    return run


@pytest.mark.slow
def test_train_leaves_a_run_folder(tiny_run):
    names = {p.name for p in tiny_run.iterdir()}
    assert {
        "config.yaml",
        "metrics.jsonl",
        "best.safetensors",
        "last.safetensors",
        "provenance.json",
    } <= names
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [0, 1] and any(r["best"] for r in rows)
    provenance = json.loads((tiny_run / "provenance.json").read_text())
    assert {"commit", "torch", "blockmover", "data_sha256", "device", "threads"} <= set(provenance)


@pytest.mark.slow
def test_predict_and_evaluate_agree_with_an_independent_scorer(tiny_run, data_dir, tmp_path):
    preds = tmp_path / "p.jsonl"
    _run(
        "predict",
        str(tiny_run),
        "--split",
        "test",
        "--output",
        str(preds),
        "--data-dir",
        str(data_dir),
    )
    rows = [json.loads(line) for line in preds.read_text().splitlines()]
    assert {"scene", "start", "note", "source", "target"} <= set(rows[0])
    expected = independent_scores(data_dir, rows)
    printed = _run("evaluate", str(tiny_run), "--split", "test", "--data-dir", str(data_dir))
    metrics = json.loads(printed.strip().splitlines()[-1])
    for key, value in expected.items():
        assert metrics[key] == pytest.approx(value, abs=1e-3), key


@pytest.mark.slow
def test_ensemble_averages_two_different_runs(tiny_run, data_dir, tmp_path):
    """An ensemble of the run and a perturbed copy of it: `evaluate` gives what averaging the
    two members' source probabilities and targets by hand gives, and differs from each alone."""
    other = tmp_path / "other"
    shutil.copytree(tiny_run, other)
    state, meta = load_weights(tiny_run / BEST)
    generator = torch.Generator().manual_seed(0)
    noisy = {k: v + 0.3 * torch.randn(v.shape, generator=generator) for k, v in state.items()}
    save_file(noisy, str(other / BEST), metadata={k: json.dumps(v) for k, v in meta.items()})

    def scores(*runs):
        printed = _run("evaluate", *map(str, runs), "--split", "dev", "--data-dir", str(data_dir))
        return json.loads(printed.strip().splitlines()[-1])

    members = [load_run(tiny_run), load_run(other)]
    examples = load_split("dev", data_dir)
    batch = make_batch(examples, members[0].vocab)
    outs = [run_model(m, batch) for m in members]
    source = torch.stack([o["source_probs"] for o in outs]).mean(0).argmax(-1)
    target = torch.stack([o["target"] for o in outs]).mean(0) * BLOCK_LENGTH  # metres
    true_target = torch.tensor(np.stack([ex.target for ex in examples]), dtype=torch.float32)
    by_hand = {
        "source_acc": (source == batch.source).float().mean().item(),
        "target_mean": (torch.linalg.vector_norm(target - true_target, dim=-1).mean()).item()
        / BLOCK_LENGTH,
    }
    ensemble, one, two = scores(tiny_run, other), scores(tiny_run), scores(other)
    for key, value in by_hand.items():
        assert ensemble[key] == pytest.approx(value, abs=1e-4), key
    assert ensemble["target_mean"] not in (one["target_mean"], two["target_mean"])


@pytest.mark.slow
def test_same_seed_same_numbers_and_resume(tmp_path, data_dir, tiny_run):
    """A run stopped after one epoch and continued ends where an uninterrupted run ends."""
    run = tmp_path / "resumed"
    common = ["train", "--out", str(run), "--data-dir", str(data_dir), "--quiet", *TINY_SET]
    _run(*common, "--set", "train.epochs=1")  # the later --set wins
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 1
    _run(*common)
    resumed = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    straight = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    for a, b in zip(resumed, straight, strict=True):
        assert a["dev_source_acc"] == b["dev_source_acc"] and a["dev_target_mean"] == pytest.approx(
            b["dev_target_mean"], abs=1e-6
        )


@pytest.mark.slow
def test_predict_one_world_from_stdin(tiny_run, tmp_path):
    world = tmp_path / "world.json"
    world.write_text(json.dumps([[0.0, 0.0762, 0.0], [0.3, 0.0762, 0.3], [-0.4, 0.0762, 0.2]]))
    result = runner.invoke(
        app,
        ["predict", str(tiny_run), "--world", str(world), "--instruction", "-"],
        input="move the left block right\nput it on the stack\n",
    )
    assert result.exit_code == 0, result.output
    lines = [json.loads(line) for line in result.stdout.strip().splitlines()]
    assert len(lines) == 2 and all(
        len(r["source_probs"]) == 3 and len(r["target"]) == 3 for r in lines
    )


def test_clear_errors(tmp_path, data_dir):
    bad_key = runner.invoke(app, ["train", "--out", str(tmp_path / "x"), "--set", "train.epoch=3"])
    assert bad_key.exit_code == 2 and "train.epochs" in bad_key.output  # lists the valid keys
    no_config = runner.invoke(app, ["train", "--out", str(tmp_path / "x"), "--config", "nope"])
    assert no_config.exit_code == 2 and "full" in no_config.output
    no_data = runner.invoke(app, ["evaluate", str(tmp_path), "--data-dir", str(tmp_path)])
    assert no_data.exit_code == 2 and "Traceback" not in no_data.output
    missing = runner.invoke(
        app,
        ["train", "--out", str(tmp_path / "y"), "--data-dir", str(tmp_path / "none"), *TINY_SET],
    )
    assert missing.exit_code == 2 and "trainset_blank.json.gz" in missing.output
    typo = runner.invoke(
        app, ["train", "--out", str(tmp_path / "z"), "--set", "loss.target=samplng"]
    )
    assert typo.exit_code == 2 and "expectation, sampling" in typo.output
    assert not (tmp_path / "z").exists()  # refused when the config loads, before any training


def test_console_script_help():
    result = subprocess.run(
        [sys.executable, "-m", "blockmover.cli", "--help"], capture_output=True, text=True
    )
    assert result.returncode == 0 and "train" in result.stdout and "evaluate" in result.stdout


def test_python_dash_m_blockmover_runs_the_commands():
    result = subprocess.run(
        [sys.executable, "-m", "blockmover", "--help"], capture_output=True, text=True
    )
    assert result.returncode == 0 and "Usage: blockmover" in result.stdout


def test_render_without_a_run_folder_uses_the_shipped_weights(tmp_path):
    world = tmp_path / "world.json"
    world.write_text(json.dumps([[-0.3, 0.0762, 0.4], [0.25, 0.0762, 0.4]]))
    out = tmp_path / "mine.png"
    args = ["render", "--world", str(world), "--instruction", "move the left block", "-o", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    curves = runner.invoke(app, ["render", "--curves", "-o", str(tmp_path / "c.svg")])
    assert curves.exit_code == 2 and "give its run folder" in curves.output


def test_render_examples_and_curves(tiny_run, data_dir, tmp_path):
    common = [str(tiny_run), "--split", "dev", "--data-dir", str(data_dir)]
    one = runner.invoke(app, ["render", *common, "--index", "3", "-o", str(tmp_path / "a.png")])
    assert one.exit_code == 0, one.output
    assert (tmp_path / "a.png").stat().st_size > 0
    worst = runner.invoke(app, ["render", *common, "--worst", "2", "-o", str(tmp_path / "w")])
    assert worst.exit_code == 0, worst.output
    assert [p.name.split("-")[:3] for p in sorted((tmp_path / "w").iterdir())] == [
        ["worst", "00", "dev"],
        ["worst", "01", "dev"],
    ]
    curves = runner.invoke(
        app, ["render", str(tiny_run), "--curves", "-o", str(tmp_path / "c.svg")]
    )
    assert curves.exit_code == 0 and (tmp_path / "c.svg").exists()
    bad = runner.invoke(app, ["render", *common, "--index", "999", "-o", str(tmp_path / "b.png")])
    assert bad.exit_code == 2 and "--index 999" in bad.output
