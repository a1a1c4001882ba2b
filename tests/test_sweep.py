"""`blockmover sweep` (issue 15): the space file's checks, and a tiny sweep on the tests' Ray whose
trials are ordinary run folders and whose best-trial.yaml trains through `train --config`."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from blockmover.checkpoint import read_metrics
from blockmover.cli import app
from blockmover.config import config_from_dict, config_to_dict, load_config
from blockmover.errors import ConfigError
from blockmover.experiments.sweep import load_sweep, shipped_sweeps

runner = CliRunner()
TINY_BASE = textwrap.dedent("""
    model: {embedding_dim: 16, hidden_dim: 16, block_dim: 8, cnn_filters: 4, offset_hidden: 8}
    train: {batch_size: 128}
""")


def _space(tmp_path: Path, text: str) -> Path:
    (tmp_path / "tiny.yaml").write_text(TINY_BASE)
    path = tmp_path / "space.yaml"
    path.write_text(textwrap.dedent(text))
    return path


GOOD = """
    base: tiny.yaml
    space:
      train.lr: loguniform(1e-4, 1e-2)
      model.dropout: [0.1, 0.3]
      model.cnn_filters: randint(2, 6)
      model.cnn_kernel_sizes: [[2, 3], [3, 4, 5]]
    trials: 3
    max_epochs: 2
    grace_epochs: 1
"""


def test_a_good_space_file_loads(tmp_path: Path) -> None:
    sweep = load_sweep(_space(tmp_path, GOOD))
    assert sweep.base == str((tmp_path / "tiny.yaml").resolve())  # relative to the space file
    assert [d.kind for d in sweep.dimensions] == ["loguniform", "choice", "randint", "choice"]
    assert sweep.metric.value == "combined" and sweep.max_epochs == 2 and sweep.trials == 3
    cfg = sweep.config({"model.cnn_kernel_sizes": [2, 3], "model.cnn_filters": 6}, threads=1)
    assert cfg.model.cnn_kernel_sizes == [2, 3] and cfg.model.cnn_filters == 6
    assert cfg.train.epochs == 2 and cfg.train.selection.value == "combined"


def test_the_shipped_example_space_is_valid() -> None:
    sweep = load_sweep("full-8")  # found by name
    assert sweep.path == shipped_sweeps()["full-8"] and sweep.base == "full"
    assert sweep.trials == 8 and sweep.max_epochs == 20


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        (
            "base: full\nspace: {train.lr: [0.001]}\ntrials: 2\nepochs: 3\n",
            ["unknown key", "epochs"],
        ),
        ("base: full\nspace: {train.lr: [0.001]}\n", ["'trials' is missing"]),
        (
            "base: nope\nspace: {train.lr: [0.001]}\ntrials: 2\n",
            ["base:", "no config named 'nope'"],
        ),
        (
            "base: full\nspace: {train.lrr: [0.001]}\ntrials: 2\n",
            ["unknown config key 'train.lrr'"],
        ),
        ("base: full\nspace: {train.lr: 'normal(0, 1)'}\ntrials: 2\n", ["not a distribution"]),
        ("base: full\nspace: {train.lr: 'loguniform(0, 1)'}\ntrials: 2\n", ["above 0"]),
        ("base: full\nspace: {train.lr: 'uniform(0.1, 0.01)'}\ntrials: 2\n", ["lower"]),
        ("base: full\nspace: {model.hidden_dim: 'randint(8, 16.5)'}\ntrials: 2\n", ["whole"]),
        (
            "base: full\nspace: {model.dropout: 'uniform(0.1, 1.5)'}\ntrials: 2\n",
            ["1.5", "model.dropout"],
        ),
        ("base: full\nspace: {model.attention: [cnn, dual, lstm]}\ntrials: 2\n", ['"lstm"', "cnn"]),
        (
            "base: full\nspace: {model.hidden_dim: 'uniform(8, 16)'}\ntrials: 2\n",
            ["model.hidden_dim"],
        ),
        (
            "base: full\nspace: {train.epochs: [2, 3]}\ntrials: 2\n",
            ["set by the sweep", "max_epochs"],
        ),
        ("base: full\nspace: {seed: [0, 1]}\ntrials: 2\n", ["set by the sweep"]),
        ("base: full\nspace: {train.lr: []}\ntrials: 2\n", ["empty list"]),
        ("base: full\nspace: {train.lr: [0.001]}\ntrials: 0\n", ["trials", "1 or more"]),
        (
            "base: full\nspace: {train.lr: [0.001]}\ntrials: 2\nmetric: accuracy\n",
            ["metric", "dev_loss"],
        ),
        (
            "base: full\nspace: {train.lr: [0.001]}\ntrials: 2\nmax_epochs: 2\ngrace_epochs: 3\n",
            ["grace_epochs"],
        ),
        ("- base\n- full\n", ["a mapping"]),
        ("base: [full\n", ["not valid YAML"]),
    ],
)
def test_a_bad_space_file_is_one_clear_error(tmp_path: Path, text: str, fragments) -> None:
    path = tmp_path / "space.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_sweep(path)
    message = str(caught.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message


def test_the_cli_says_so_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "space.yaml"
    path.write_text("base: full\nspace: {train.lr: 'normal(0, 1)'}\ntrials: 2\n")
    result = runner.invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "not a distribution" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_tiny_sweep_writes_its_trials_and_a_best_config_that_trains(
    tmp_path: Path, data_dir: Path, ray_cluster
) -> None:
    space = _space(tmp_path, GOOD)
    out, runs = tmp_path / "out", tmp_path / "runs"
    args = [
        "sweep",
        str(space),
        "--out",
        str(out),
        "--runs",
        str(runs),
        "--data-dir",
        str(data_dir),
    ]
    result = runner.invoke(app, [*args, "--device", "cpu"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "trials.json").read_text())
    trials = summary["trials"]
    assert len(trials) == 3 and summary["metric"] == "combined"
    for trial in trials:  # every trial is an ordinary run folder, trained by train()
        folder = Path(trial["folder"])
        assert folder.parent == runs.resolve() and folder.name == f"space-{trial['trial']}"
        rows = read_metrics(folder)
        assert len(rows) == trial["epochs"] >= 1 and trial["status"] in (
            "finished",
            "stopped early",
        )
        assert (folder / "best.safetensors").exists() and not (folder / "eval-test.json").exists()
        cfg = config_from_dict(json.loads((folder / "config.json").read_text()))
        assert cfg.train.lr == pytest.approx(trial["params"]["train.lr"])
        assert cfg.model.dropout == trial["params"]["model.dropout"] in (0.1, 0.3)
        assert 2 <= cfg.model.cnn_filters <= 6 and cfg.train.epochs == 2
        best = [r for r in rows if r["best"]][-1]
        assert trial["score"] == best["selection"] and trial["best_epoch"] == best["epoch"]
    scores = [t["score"] for t in trials]
    assert scores == sorted(scores) and summary["best"] == trials[0]["trial"]
    table = (out / "trials.md").read_text()
    assert all(t["trial"] in table for t in trials) and f"{trials[0]['trial']} (best)" in table
    # best-trial.yaml: the best trial's whole config, named after its file, not `best`
    best_cfg = load_config(str(out / "best-trial.yaml"))
    trained = config_from_dict(json.loads((Path(trials[0]["folder"]) / "config.json").read_text()))
    assert best_cfg.name == "best-trial"
    mine, theirs = config_to_dict(best_cfg), config_to_dict(trained)
    assert {**mine, "name": "?"} == {**theirs, "name": "?"}  # threads too: they move numbers
    again = runner.invoke(
        app,
        [
            "train",
            "--config",
            str(out / "best-trial.yaml"),
            "--out",
            str(tmp_path / "again"),
            "--set",
            "train.epochs=1",
            "--data-dir",
            str(data_dir),
            "--quiet",
        ],
    )
    assert again.exit_code == 0, again.output
    assert len(read_metrics(tmp_path / "again")) == 1
