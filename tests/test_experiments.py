"""The harness subpackage: the old module names are the moved modules, and `compare`'s
statistics on toy scorings (B - A, paired by seed; the intervals come from one bootstrap)."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from blockmover import evaluate
from blockmover.cli import app
from blockmover.errors import InputError
from blockmover.experiments import compare
from blockmover.experiments.kfold import parse_arm, seeds_of
from blockmover.experiments.tables import Scored


@pytest.mark.parametrize("name", ["runner", "sweep", "cluster", "tables", "floors", "paper"])
def test_the_old_module_names_are_the_experiments_modules(name: str) -> None:
    old = importlib.import_module(f"blockmover.{name}")
    assert old is importlib.import_module(f"blockmover.experiments.{name}")


def test_arms_and_seeds_parse_and_bad_ones_name_the_option() -> None:
    assert parse_arm("lh=last-hidden:train.epochs=40,model.dropout=0.1") == (
        "lh",
        ("last-hidden", ["train.epochs=40", "model.dropout=0.1"]),
    )
    assert seeds_of("3") == [3] and seeds_of("0-4") == [0, 1, 2, 3, 4]
    for bad, option in (("full", "--arm"), ("=full", "--arm")):
        with pytest.raises(InputError, match=option):
            parse_arm(bad)
    with pytest.raises(InputError, match="--seeds"):
        seeds_of("a-b")


def _scored(correct: list[int], error: list[float], moves: list[tuple[str, int]]) -> Scored:
    errors = {"source_correct": np.array(correct, bool), "target_error": np.array(error)}
    errors["source_error"] = np.zeros(len(correct))  # what a k-fold's folds are summed with
    return Scored(
        {"source_acc": float(np.mean(correct)), "target_mean": float(np.mean(error))}, errors, moves
    )


def test_compare_runs_is_b_minus_a_paired_by_seed(monkeypatch) -> None:
    moves = [("s1", 0), ("s1", 0), ("s1", 1), ("s2", 0), ("s2", 1), ("s3", 0)]
    runs = {
        "A-0": _scored([0, 0, 1, 0, 0, 1], [3, 3, 3, 3, 3, 3], moves),
        "A-1": _scored([0, 1, 1, 0, 0, 1], [2, 2, 2, 2, 2, 2], moves),
        "B-0": _scored([1, 1, 1, 1, 0, 1], [1, 1, 1, 1, 1, 1], moves),
        "B-1": _scored([1, 1, 1, 1, 1, 1], [2, 2, 2, 2, 2, 2], moves),
    }
    monkeypatch.setattr(compare, "run_errors", lambda run, split, data_dir=None, dataset="blank", readout=None, mirror_average=None: runs[run])  # fmt: skip
    monkeypatch.setattr(compare, "touches_a_block", lambda *a: np.array([1, 0, 1, 0, 1, 0], bool))
    report = compare.compare_runs("A", "B", "dev", [0, 1])
    source, target = report["b_minus_a"]["source_acc"], report["b_minus_a"]["target_mean"]
    # per example, seed-averaged: source (1+1)/2, (1+0)/2, 0, 1, (0+1)/2, 0 -> mean 0.5
    assert source[0] == pytest.approx(0.5) and target[0] == pytest.approx(-1.0)
    assert target[1] == pytest.approx((-1.0, -1.0))  # every example moved by the same -1
    assert report["b_minus_a_scene_interval"]["target_mean"] == pytest.approx((-1.0, -1.0))
    low, high = source[1]
    assert 0 <= low <= 0.5 <= high <= 1
    assert report["A"]["source_acc"][0] == pytest.approx(np.mean([2 / 6, 3 / 6]))
    assert report["B"]["per_seed"] == [[5 / 6, 1.0], [1.0, 2.0]]
    lines = compare.summary(report)
    assert "B - A source_acc: +50.0 points" in lines[3]


def test_compare_on_the_labeled_data_scores_its_split(monkeypatch) -> None:
    moves = [("7_num0", 0), ("7_num0", 1), ("9_logo3", 0)]
    asked = []

    def run_errors(run, split, data_dir=None, dataset="blank", readout=None, mirror_average=None):
        asked.append((run, split, dataset))
        return _scored([1, 1, 0] if run.startswith("B") else [1, 0, 0], [1, 1, 1], moves)

    monkeypatch.setattr(compare, "run_errors", run_errors)
    monkeypatch.setattr(compare, "touches_a_block", lambda *a: np.array([1, 0, 1], bool))
    report = compare.compare_runs("A", "B", "dev", [0], dataset="labeled")
    assert asked == [("A-0", "dev", "labeled"), ("B-0", "dev", "labeled")]
    assert report["dataset"] == "labeled" and report["b_minus_a"]["source_acc"][0] == pytest.approx(
        1 / 3
    )
    assert compare.summary(report)[0].startswith("labeled dev; seeds 0")


def test_compare_reads_one_run_two_ways(monkeypatch) -> None:
    moves = [("7_num0", 0), ("7_num0", 1), ("9_logo3", 0)]
    asked = []

    def run_errors(run, split, data_dir=None, dataset="blank", readout=None, mirror_average=None):
        asked.append((run, readout))
        return _scored([1, 1, 0], [0.5, 1.0, 2.0] if readout == "grid" else [1, 1, 2], moves)

    monkeypatch.setattr(compare, "run_errors", run_errors)
    monkeypatch.setattr(compare, "touches_a_block", lambda *a: np.array([1, 0, 1], bool))
    report = compare.compare_runs("F", "F", "dev", [0], dataset="labeled", readouts=(None, "grid"))
    assert asked == [("F-0", None), ("F-0", "grid")]
    assert report["F"]["target_mean"][0] == pytest.approx(4 / 3)
    assert report["F (grid)"]["target_mean"][0] == pytest.approx(3.5 / 3)
    assert report["b_minus_a"]["source_acc"][0] == 0  # a read-out leaves the source
    assert report["b_minus_a"]["target_mean"][0] == pytest.approx(-0.5 / 3)
    assert "F (grid): source acc" in compare.summary(report)[2]


def test_compare_reads_one_run_both_ways_on_a_split_and_on_probes(monkeypatch) -> None:
    moves = [("7_num0", 0), ("7_num0", 1), ("9_logo3", 0)]
    asked, loaded = [], []

    def run_errors(run, split, data_dir=None, dataset="blank", readout=None, mirror_average=None):
        asked.append((run, mirror_average))
        return _scored([1, 1, 0], [1, 1, 1] if mirror_average == "none" else [1, 1, 2], moves)

    monkeypatch.setattr(compare, "run_errors", run_errors)
    monkeypatch.setattr(compare, "touches_a_block", lambda *a: np.array([1, 0, 1], bool))
    report = compare.compare_runs("F", "F", "dev", [0], mirror_averages=("none", None))
    assert asked == [("F-0", "none"), ("F-0", None)]
    assert report["F (mirror none)"]["target_mean"][0] == pytest.approx(1.0)
    assert report["b_minus_a"]["target_mean"][0] == pytest.approx(1 / 3)

    def probe_errors_of(run, probes, mirror_average=None):
        loaded.append((run, mirror_average))
        return {"source_correct": np.ones(len(probes)), "target_error": np.zeros(len(probes))}

    monkeypatch.setattr(compare, "probe_errors_of", probe_errors_of)
    report = compare.compare_probes("F", "F", [0], mirror_averages=(None, "every"))
    assert loaded == [("F-0", None), ("F-0", "every")]
    assert {"F", "F (mirror every)"} <= set(report)
    assert compare.side_name("F", "grid", "none") == "F (grid, mirror none)"


def test_an_ensemble_side_is_one_model_paired_with_every_seed_of_the_other(monkeypatch) -> None:
    moves = [("s1", 0), ("s1", 1), ("s2", 0)]
    runs = {
        "A-0": _scored([0, 0, 1], [3, 3, 3], moves),
        "A-1": _scored([0, 1, 1], [1, 1, 1], moves),
    }
    asked = []

    def run_errors(run, split, data_dir=None, dataset="blank", readout=None, mirror_average=None):
        asked.append(run)
        return runs.get(run, runs["A-0"])

    def load_runs(names, mirror_average=None):
        asked.append(tuple(names))
        return names

    monkeypatch.setattr(compare, "run_errors", run_errors)
    monkeypatch.setattr(evaluate, "load_runs", load_runs)
    monkeypatch.setattr(evaluate, "evaluate_members", lambda members, *a, **k: members)
    monkeypatch.setattr(compare, "scored_result", lambda r: _scored([1, 1, 1], [2, 2, 2], moves))
    monkeypatch.setattr(compare, "touches_a_block", lambda *a: np.array([1, 0, 1], bool))
    report = compare.compare_runs("A", "B", "dev", [0, 1], members=(None, [0, 1, 2]))
    assert asked == ["A-0", "A-1", ("B-0", "B-1", "B-2")]  # the ensemble is scored once
    ensemble = "B (seeds 0,1,2 as one)"
    assert (
        report[ensemble]["per_seed"] == [[1.0, 2.0]] and report[ensemble]["source_acc"][1] is None
    )
    # B - A, averaged over A's seeds: source (1 + 1)/2, (1 + 0)/2, 0; target (-1 + 1)/2 each
    assert report["b_minus_a"]["source_acc"][0] == pytest.approx(0.5)
    assert report["b_minus_a"]["target_mean"][0] == pytest.approx(0.0)
    assert report["members"] == [None, [0, 1, 2]]
    assert compare.summary(report)[2].startswith(f"  {ensemble}: source acc 100.0%, target")

    asked.clear()
    monkeypatch.setattr(compare, "touches_a_block", lambda *a: np.ones(6, bool))  # two folds
    report = compare.compare_runs("A", "B", "dev", [0], folds=2, members=([0], [0, 1]))
    # on the k-fold one ensemble a fold; a one-seed ensemble is that seed's run
    assert asked == [
        "A-fold0-0",
        "A-fold1-0",
        ("B-fold0-0", "B-fold0-1"),
        ("B-fold1-0", "B-fold1-1"),
    ]


def test_an_ensemble_side_answers_the_probes_of_each_fold_once(monkeypatch) -> None:
    loaded = []

    def probe_errors_of(run, probes, mirror_average=None):
        loaded.append(run)
        right = float(isinstance(run, list))  # the ensemble gets every source right, A none
        return {
            "source_correct": np.full(len(probes), right),
            "target_error": np.zeros(len(probes)),
        }

    monkeypatch.setattr(compare, "probe_errors_of", probe_errors_of)
    report = compare.compare_probes("A", "B", [0, 1], members=(None, [3, 4]))
    assert loaded == ["A-0", "A-1", ["B-3", "B-4"]]
    assert report["b_minus_a"]["source_acc"][0] == pytest.approx(1.0)
    assert {"A", "B (seeds 3,4 as one)"} <= set(report)


def test_compare_checks_the_members_it_is_given() -> None:
    for option in ("--members", "--baseline-members"):
        result = CliRunner().invoke(app, ["compare", "A", "B", option, "0,1"])
        assert result.exit_code == 2 and f"{option} takes a seed or a range" in result.output
    result = CliRunner().invoke(app, ["compare", "A", "--curves", "--members", "0-2"])
    assert result.exit_code == 2 and "drop --members" in result.output


def test_compare_checks_the_mirror_averages_it_is_given() -> None:
    for option in ("--mirror-average", "--baseline-mirror-average"):
        result = CliRunner().invoke(app, ["compare", "A", "B", option, "both"])
        assert result.exit_code == 2 and "mirror average cannot be 'both'" in result.output


def test_compare_checks_the_readouts_it_is_given() -> None:
    result = CliRunner().invoke(app, ["compare", "A", "B", "--readout", "mode"])
    assert result.exit_code == 2 and "read-out cannot be 'mode'" in result.output
    result = CliRunner().invoke(app, ["compare", "A", "B", "--readout", "grid", "--probes"])
    assert result.exit_code == 2 and "drop --probes" in result.output


def test_compare_refuses_labeled_folds() -> None:
    result = CliRunner().invoke(app, ["compare", "A", "B", "--dataset", "labeled", "--folds", "4"])
    assert result.exit_code == 2 and "--dataset labeled" in result.output


def test_compare_needs_two_prefixes_and_says_so() -> None:
    result = CliRunner().invoke(app, ["compare", "runs/full"])
    assert result.exit_code == 2 and "two run prefixes" in result.output


def test_compare_help_states_the_statistics() -> None:
    result = CliRunner().invoke(app, ["compare", "--help"])
    assert result.exit_code == 0
    assert "averaged over seeds" in result.output and "2000 resamples" in result.output


def test_compare_prints_json(monkeypatch) -> None:
    fake = {"split": "dev", "seeds": [0], "folds": 0, "b_minus_a": {}}
    monkeypatch.setattr(compare, "compare_runs", lambda *a: fake)
    result = CliRunner().invoke(app, ["compare", "A", "B", "--seeds", "0", "--json"])
    assert result.exit_code == 0 and json.loads(result.output) == fake
