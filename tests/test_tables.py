"""The tables from fake run folders (no data, no training): cells, rows, captions, records;
and the bootstrap over moves."""

from __future__ import annotations

import json

import numpy as np
import pytest

from blockmover.experiments.paper import TABLE1, TABLE2, published
from blockmover.experiments.tables import Run, Scored, Scorer, build_tables, cell, mean_std
from blockmover.metrics import bootstrap_moves, summarize

MOVES = {"dev": 4, "test": 8}  # moves of 9 instructions each


def _errors(split: str, correct: float, target: float) -> tuple[dict, list]:
    """Errors with the given source accuracy and target mean; source errors 0 or 2."""
    n = 9 * MOVES[split]
    hits = np.arange(n) < round(correct * n)
    errors = {
        "source_correct": hits,
        "source_error": np.where(hits, 0.0, 2.0),
        "target_error": np.full(n, target),
    }
    return errors, [(f"final_{i // 9}", 0) for i in range(n)]


class FakeScorer(Scorer):
    """Ensembles and floors made up (no models, no data); single runs read from their folder."""

    def ensemble(self, runs, split, combine):
        errors, moves = _errors(split, 0.6, 2.0 if combine == "median" else 2.5)
        return Scored(summarize(errors), errors, moves)

    def floors(self, split):
        return {
            "board-centre": {"target_mean": 4.0, "target_median": 4.1},
            "random-source": {"source_acc": 0.1, "source_mean": 5.0, "source_median": 5.1},
        }


def _fake_runs(tmp_path, configs: tuple[tuple[str, float], ...]) -> dict:
    done: dict = {}
    for config, base in configs:
        for seed in (0, 1):
            folder = tmp_path / "runs" / f"{config}-{seed}"
            folder.mkdir(parents=True)
            (folder / "best.safetensors").write_bytes(b"")
            for split in MOVES:
                errors, moves = _errors(split, base + 0.25 * seed, 3.0 + seed)
                record = {"format": 1, "split": split, "metrics": summarize(errors)}
                record["examples"] = [[scene, start, 0] for scene, start in moves]
                record["errors"] = {k: v.tolist() for k, v in errors.items()}
                (folder / f"eval-{split}.json").write_text(json.dumps(record))
            done.setdefault(config, []).append(Run(config, seed, folder))
    return done


@pytest.fixture
def runs(tmp_path):
    """full and non-joint, seeds 0 and 1, each a folder with its cached errors."""
    return _fake_runs(tmp_path, (("full", 0.5), ("non-joint", 0.4)))


def test_tables_from_run_folders(runs, tmp_path):
    paths = build_tables(runs, 2, tmp_path / "out", FakeScorer(), lambda: "WALL")
    table1 = paths["table1"].read_text().splitlines()
    assert table1[0].startswith("**Table 1: dev split** (36 instructions in 4 moves).")
    assert table1[0].endswith(" WALL") and "seeds 0–1" in table1[0]
    assert "Expectation Model w/ Ensemble: median" in table1[0]  # the lower dev target mean
    assert table1[2] == (
        "| Model | n | Source accuracy | Source median | Source mean | Target median | Target mean |"
    )
    assert table1[4:] == [
        "| Non-Joint Training for Source | 2 | 51.4 ± 17.7% | 1.00 ± 1.41 | 0.97 ± 0.35 |  |  |",
        "| *paper* | | 51.3% | 0.00 | 2.53 |  |  |",
        "| Non-Joint Training for Target | 2 |  |  |  | 3.50 ± 0.71 | 3.50 ± 0.71 |",
        "| *paper* | |  |  |  | 3.28 | 3.46 |",
        "| Full Model (Expectation) | 2 | 62.5 ± 17.7% | 0.50 ± 0.71 | 0.75 ± 0.35 | 3.50 ± 0.71 | 3.50 ± 0.71 |",
        "| *paper* | | 52.2% | 0.00 | 2.44 | 2.91 | 3.23 |",
        "| Expectation Model w/ Ensemble | 2 | 61.1% | 0.00 | 0.78 | 2.00 | 2.00 |",
        "| *paper* | | 54.1% | 0.00 | 2.35 | 2.85 | 3.14 |",
    ]  # fmt: skip
    assert paths["table2"].read_text().splitlines()[4:] == [
        "| Board centre (0, 0.1, 0) as target (floor) |  | – | – | – | 4.10 | 4.00 |",
        "| *paper* | | – | – | – | 4.08 | 4.06 |",
        "| Random source block (floor) |  | 10.0% | 5.10 | 5.00 | – | – |",
        "| Our Expectation Model | 2 | 62.5 ± 17.7% | 0.50 ± 0.71 | 0.75 ± 0.35 | 3.50 ± 0.71 | 3.50 ± 0.71 |",
        "| *paper* | | 56.1% | 0.00 | 2.21 | 2.78 | 3.07 |",
        "| *95% CI (full-0 run)* | | [12.5, 87.5]% |  |  |  | [3.00, 3.00] |",
        "| Our Expectation Model w/ Ensemble | 2 | 59.7% | 0.00 | 0.81 | 2.00 | 2.00 |",
        "| *paper* | | 56.6% | 0.00 | 2.12 | 2.65 | 2.91 |",
        "| *95% CI (ensemble)* | | [25.0, 89.0]% |  |  |  | [2.00, 2.00] |",
    ]  # fmt: skip


def test_records_carry_every_run(runs, tmp_path):
    paths = build_tables(runs, 2, tmp_path / "out", FakeScorer())
    records = json.loads(paths["results"].read_text())
    by = {(r["table"], r["key"], r["metric"]): r for r in records}
    full = by[(2, "full", "target_mean")]
    assert full["per_run"] == {"full-0": 3.0, "full-1": 4.0}
    assert full["value"] == 3.5 and full["std"] == pytest.approx(np.std([3, 4], ddof=1))
    assert full["paper"] == 3.07 and full["ci95"] == [3.0, 3.0] and full["ci95_of"] == "full-0"
    assert by[(2, "full", "source_acc")]["per_run"] == {"full-0": 0.5, "full-1": 0.75}
    ensemble = by[(2, "full-ensemble", "target_mean")]
    assert ensemble["per_run"] is None and ensemble["combine"] == "median"
    assert ensemble["value"] == 2.0 and ensemble["runs"] == ["full-0", "full-1"]
    assert by[(2, "board-centre", "source_acc")]["value"] is None
    assert (1, "non-joint-source", "target_mean") not in by  # a row reports its columns only


def test_beyond_the_paper_rows_only_with_best_runs(runs, tmp_path):
    plain = build_tables(runs, 2, tmp_path / "plain", FakeScorer())
    assert "Beyond the paper" not in plain["table1"].read_text() + plain["table2"].read_text()
    done = runs | _fake_runs(tmp_path / "b", (("best", 0.6),))
    paths = build_tables(done, 2, tmp_path / "out", FakeScorer())
    assert paths["table1"].read_text().splitlines()[-1] == (
        "| Beyond the paper: `best` | 2 | 73.6 ± 17.7% | 0.00 ± 0.00 | 0.53 ± 0.35 | 3.50 ± 0.71 | 3.50 ± 0.71 |"
    )  # fmt: skip
    table2 = paths["table2"].read_text().splitlines()
    assert table2[-4:] == [
        "| Beyond the paper: `best` | 2 | 72.2 ± 17.7% | 0.00 ± 0.00 | 0.56 ± 0.35 | 3.50 ± 0.71 | 3.50 ± 0.71 |",
        "| *95% CI (best-0 run)* | | [25.0, 89.0]% |  |  |  | [3.00, 3.00] |",
        "| Beyond the paper: `best` w/ Ensemble (mean) | 2 | 59.7% | 0.00 | 0.81 | 2.50 | 2.50 |",
        "| *95% CI (ensemble)* | | [25.0, 89.0]% |  |  |  | [2.50, 2.50] |",
    ]  # fmt: skip
    records = json.loads(paths["results"].read_text())
    ensemble = next(r for r in records if r["key"] == "best-ensemble")
    assert ensemble["combine"] == "mean"  # fixed in advance, although median scores lower here
    assert "`best` w/ Ensemble (mean): mean" in table2[0]


def test_row_specs_and_published_numbers():
    assert [r.key for r in TABLE2[:2]] == ["board-centre", "random-source"]
    assert all(r.configs for r in TABLE1) and len({r.key for r in TABLE1}) == len(TABLE1)
    assert published("full", "test")["target_mean"] == 3.07
    assert published("full-ensemble", "dev")["source_acc"] == pytest.approx(0.541)
    assert published("random-source", "test") is None and published("full", "train") is None


def test_bootstrap_resamples_moves_not_examples():
    # 80 moves of 9 instructions; within a move errors vary, but every move has the same ones
    target = np.tile(np.arange(9, dtype=float), 80)
    correct = np.tile(np.arange(9) < 5, 80)
    moves = [(f"scene{m // 10}", m % 10) for m in range(80) for _ in range(9)]
    errors = {"source_correct": correct, "target_error": target}
    by_move = bootstrap_moves(errors, moves)
    assert by_move["target_mean"] == pytest.approx((4.0, 4.0))
    assert by_move["source_acc"] == pytest.approx((5 / 9, 5 / 9))
    by_example = bootstrap_moves(errors, list(range(len(target))))
    assert by_example["target_mean"][1] - by_example["target_mean"][0] > 0.2


def test_bootstrap_interval_is_seeded_and_covers_the_estimate():
    rng = np.random.default_rng(1)
    move_error = rng.uniform(1, 6, 80)
    target = np.repeat(move_error, 9) + rng.normal(0, 0.1, 720)
    errors = {"source_correct": np.repeat(rng.random(80) < 0.5, 9), "target_error": target}
    moves = np.repeat(np.arange(80), 9).tolist()
    a, b = bootstrap_moves(errors, moves), bootstrap_moves(errors, moves)
    assert a == b
    lo, hi = a["target_mean"]
    assert lo < target.mean() < hi and hi - lo > 0.3  # spread of the move means / sqrt(80)
    assert bootstrap_moves(errors, moves, seed=1) != a


def test_mean_std_and_cells():
    mean, std = mean_std([0.50, 0.52, 0.54])
    assert mean == pytest.approx(0.52) and std == pytest.approx(0.02)  # ddof=1
    assert mean_std([3.0]) == (3.0, None)
    assert cell("source_acc", 0.5234, 0.0112) == "52.3 ± 1.1%"
    assert cell("source_acc", 0.561) == "56.1%"
    assert cell("target_mean", 3.1234, 0.0456) == "3.12 ± 0.05"
    assert cell("target_median", None) == "–" and cell("target_mean", float("nan")) == "–"
