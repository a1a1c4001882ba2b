"""`blockmover reproduce` on tiny models, on the tests' Ray: tables, reuse, resume, failures;
ensembles."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch
from rich.console import Console
from toys import TINY, tiny_config, toy_batch
from typer.testing import CliRunner

from blockmover.cli import app
from blockmover.config import config_to_dict, load_config
from blockmover.experiments.runner import plan_runs, reproduce
from blockmover.metrics import bootstrap_moves
from blockmover.model import build_model
from blockmover.predict import TrainedModel, predict

TINY_TRAIN = [*TINY, "train.epochs=2", "train.batch_size=128"]
runner = CliRunner()


def _console() -> Console:
    return Console(file=io.StringIO(), width=200)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory, data_dir, ray_cluster):
    """full and sampling, seeds 0 and 1, two epochs each."""
    root = tmp_path_factory.mktemp("reproduce")
    return root, _reproduce_small(root, data_dir)


def _reproduce_small(root, data_dir):
    """full and sampling, seeds 0 and 1, tiny models, into root."""
    return reproduce(
        seeds=2,
        out=root / "results",
        runs=root / "runs",
        jobs=2,
        data_dir=data_dir,
        configs=["full", "sampling"],
        overrides=TINY_TRAIN,
        console=_console(),
    )


@pytest.mark.slow
def test_trains_everything_and_writes_the_tables(reproduced):
    root, report = reproduced
    assert sorted(report.training.trained) == ["full-0", "full-1", "sampling-0", "sampling-1"]
    assert not report.failed and not report.training.reused
    table1 = (root / "results" / "table1.md").read_text()
    table2 = (root / "results" / "table2.md").read_text()
    for label in (
        "Annealed Sampling Loss",
        "Full Model (Expectation)",
        "Expectation Model w/ Ensemble",
        "Sampling Model w/ Ensemble",
    ):
        assert f"| {label} | 2 |" in table1
    for label in (
        "Our Expectation Model",
        "Our Sampling Model",
        "Our Expectation Model w/ Ensemble",
        "Our Sampling Model w/ Ensemble",
    ):
        assert f"| {label} | 2 |" in table2
    assert "Dual Attention" not in table1 and "CNN + Dual" not in table2  # dual not trained
    assert "dev split" in table1 and "test split" in table2 and "ddof=1" in table2
    assert "*95% CI (full-0 run)*" in table2 and "*95% CI (ensemble)*" in table2
    assert table2.count("*paper*") >= 4


@pytest.mark.slow
def test_results_json_agrees_with_the_run_folders(reproduced):
    root, _ = reproduced
    records = json.loads((root / "results" / "results.json").read_text())
    by = {(r["table"], r["key"], r["metric"]): r for r in records}
    per_run = [
        json.loads((root / "runs" / f"full-{s}" / "eval-test.json").read_text())["metrics"]
        for s in (0, 1)
    ]
    row = by[(2, "full", "target_mean")]
    values = [m["target_mean"] for m in per_run]
    assert row["value"] == pytest.approx(np.mean(values))
    assert row["std"] == pytest.approx(np.std(values, ddof=1))
    assert row["seeds"] == [0, 1] and row["n_seeds"] == 2 and row["split"] == "test"
    assert row["per_run"] == {"full-0": values[0], "full-1": values[1]}
    assert row["unit"] == "block lengths" and row["paper"] == 3.07
    assert row["ci95"] is not None and row["ci95_of"] == "full-0"
    assert by[(2, "full", "source_acc")]["unit"] == "fraction"
    ensemble = by[(2, "full-ensemble", "target_mean")]
    assert ensemble["std"] is None and ensemble["combine"] in ("mean", "median")
    assert ensemble["per_run"] is None
    assert ensemble["combine"] == by[(1, "full-ensemble", "target_mean")]["combine"]  # from dev
    assert by[(1, "full", "target_mean")]["ci95"] is None  # intervals only on Table 2's headline


@pytest.mark.slow
def test_a_second_run_trains_nothing(reproduced, data_dir):
    root, _ = reproduced
    watched = [
        p
        for run in (root / "runs").iterdir()
        for p in (run / "best.safetensors", run / "eval-test.json", run / "metrics.jsonl")
    ]
    before = {p: p.stat().st_mtime_ns for p in watched}
    again = _reproduce_small(root, data_dir)
    assert again.training.trained == [] and len(again.training.reused) == 4
    assert {p: p.stat().st_mtime_ns for p in watched} == before  # nor re-scored


@pytest.mark.slow
def test_a_half_trained_run_is_finished_and_a_broken_one_reported(tmp_path, data_dir, ray_cluster):
    runs = tmp_path / "runs"
    common = dict(out=tmp_path / "results", runs=runs, jobs=2, data_dir=data_dir)
    once = [*TINY_TRAIN, "train.epochs=1"]
    reproduce(seeds=1, configs=["full"], overrides=once, console=_console(), **common)
    first = (runs / "full-0" / "metrics.jsonl").read_text()
    started = (runs / "full-0" / "provenance.json").stat().st_mtime_ns
    # full-1: a folder of the right config whose saved state is garbage
    broken = runs / "full-1"
    broken.mkdir()
    cfg = load_config("full", [*TINY_TRAIN, "seed=1"])
    (broken / "config.json").write_text(json.dumps(config_to_dict(cfg)))
    (broken / "state.pt").write_text("not a checkpoint")
    console = _console()
    report = reproduce(seeds=2, configs=["full"], overrides=TINY_TRAIN, console=console, **common)
    assert report.training.trained == ["full-0"] and list(report.failed) == ["full-1"]
    lines = (runs / "full-0" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2 and lines[0] == first.strip()  # resumed: epoch 0 kept as it was
    assert (runs / "full-0" / "provenance.json").stat().st_mtime_ns == started
    shown = console.file.getvalue()
    assert "full-1 failed" in shown and "not a blockmover resume state" in shown  # the log's tail
    assert shown.count("full-1 failed") == 1  # reported once: a run's own error is not retried
    assert (broken / "train.log").read_text().count("attempt on") == 1
    assert "Traceback" not in shown
    table1 = (tmp_path / "results" / "table1.md").read_text()
    assert "| Full Model (Expectation) | 1 |" in table1  # the failed run is left out


@pytest.mark.slow
def test_cli_refuses_to_reuse_a_folder_of_another_config(reproduced, data_dir, tmp_path):
    root, _ = reproduced
    result = runner.invoke(
        app,
        [
            "reproduce",
            "--seeds",
            "1",
            "--configs",
            "full",
            "--runs",
            str(root / "runs"),  # holds tiny runs, not the shipped full config
            "--out",
            str(tmp_path / "results"),
            "--data-dir",
            str(data_dir),
            "--device",
            "cpu",
        ],
    )
    assert result.exit_code == 1 and "another config" in result.output
    assert "model.hidden_dim" in result.output
    bad = runner.invoke(app, ["reproduce", "--configs", "nope", "--runs", str(tmp_path)])
    assert bad.exit_code == 2 and "full" in bad.output and "best" in bad.output


def test_best_is_planned_only_when_named(tmp_path):
    from blockmover.experiments.runner import BEYOND_PAPER, table_configs

    assert "best" in BEYOND_PAPER and "best" not in table_configs()  # the default set: the paper's
    assert [s.name for s in plan_runs(["full", "best"], 2, tmp_path)] == [
        "full-0",
        "full-1",
        "best-0",
        "best-1",
    ]


@pytest.mark.slow
def test_evaluate_bootstrap_uses_the_same_intervals(reproduced, data_dir):
    root, _ = reproduced
    run = root / "runs" / "full-0"
    args = ["evaluate", str(run), "--split", "test", "--data-dir", str(data_dir)]
    plain = runner.invoke(app, args)
    with_ci = runner.invoke(app, [*args, "--bootstrap", "300"])
    assert plain.exit_code == 0 and with_ci.exit_code == 0, with_ci.output
    assert "ci95" not in plain.stdout.strip().splitlines()[-1]
    line = json.loads(with_ci.stdout.strip().splitlines()[-1])
    cached = json.loads((run / "eval-test.json").read_text())
    moves = [(scene, start) for scene, start, _ in cached["examples"]]
    errors = {k: np.asarray(v) for k, v in cached["errors"].items()}
    expected = bootstrap_moves(errors, moves, resamples=300)
    assert line["source_acc_ci95"] == pytest.approx(list(expected["source_acc"]))
    assert line["target_mean_ci95"] == pytest.approx(list(expected["target_mean"]))
    assert line["target_mean_ci95"][0] <= line["target_mean"] <= line["target_mean_ci95"][1]


def test_median_combine_differs_from_mean_on_three_members():
    vocab, batch = toy_batch(size=4, blocks=5)
    cfg = tiny_config("full")
    members = []
    for seed in range(3):
        torch.manual_seed(seed)
        model = build_model(cfg.model, len(vocab)).eval()
        members.append(TrainedModel(None, cfg, vocab, model, 0))
    singles = np.stack([predict([m], batch).target for m in members])  # (3, B, 3)
    mean, median = predict(members, batch), predict(members, batch, combine="median")
    assert np.allclose(mean.target, singles.mean(0), atol=1e-6)
    assert np.allclose(median.target, np.median(singles, 0), atol=1e-6)
    assert not np.allclose(mean.target, median.target)
    assert np.array_equal(mean.source, median.source)  # only the target changes
    assert np.allclose(mean.source_probs, median.source_probs)
    with pytest.raises(ValueError, match="combine"):
        predict(members, batch, combine="mode")


def test_plan_puts_the_headline_first_then_each_seeds_longest_runs(tmp_path):
    configs = ["dual", "full", "last-hidden", "non-joint", "sampling"]
    names = [spec.name for spec in plan_runs(configs, 2, tmp_path)]
    assert names == [
        *["full-0", "sampling-0", "full-1", "sampling-1"],
        *["non-joint-0", "dual-0", "last-hidden-0", "non-joint-1", "dual-1", "last-hidden-1"],
    ]
