"""`blockmover compare --probes`: each k-fold run answers the probes of the worlds its fold held
out, every train-world probe once, and the paired difference is B - A."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
from typer.testing import CliRunner

import blockmover.api
from blockmover.cli import app
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import load_split, split_folds
from blockmover.probes import SHIPPED, read_probes


def test_kfold_runs_answer_their_held_out_worlds_and_the_difference_is_b_minus_a(
    data_dir, monkeypatch
) -> None:
    monkeypatch.setenv("BLOCKMOVER_DATA", str(data_dir))
    probes = {(p.instruction, str(p.world)): p for p in read_probes(SHIPPED)}
    asked: dict[str, list] = {}

    def fake_load(run: str, mirror_average=None):
        """A: never the source, the target one block off; B: always right."""
        right = run.startswith("B")

        def predict_many(worlds, instructions):
            answers = [probes[(text, str(w))] for w, text in zip(worlds, instructions, strict=True)]
            asked[run] = answers
            return [
                SimpleNamespace(
                    source=p.source if right else -1,
                    target=np.add(p.target, [0.0 if right else BLOCK_LENGTH, 0.0, 0.0]),
                )
                for p in answers
            ]

        return SimpleNamespace(predict_many=predict_many)

    monkeypatch.setattr(blockmover.api, "load", fake_load)
    args = ["compare", "A", "B", "--probes", "--folds", "4", "--seeds", "0", "--json"]
    result = CliRunner().invoke(app, [*args, "--data-dir", str(data_dir)])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    train = load_split("train", data_dir)
    for fold in range(4):
        held = {ex.scene for ex in split_folds(train, 4, fold)[1]}
        for side in ("A", "B"):
            scenes = {p.scene for p in asked[f"{side}-fold{fold}-0"]}
            assert scenes and scenes <= held
    answered = [p for run, ps in asked.items() if run.startswith("A") for p in ps]
    train_probes = [p for p in probes.values() if p.split == "train"]
    assert len(answered) == len(train_probes) == report["probes"]
    assert report["A"]["source_acc"][0] == 0.0 and report["B"]["source_acc"][0] == 1.0
    source, target = report["b_minus_a"]["source_acc"], report["b_minus_a"]["target_mean"]
    assert source[0] == 1.0 and source[1] == [1.0, 1.0]
    assert np.isclose(target[0], -1.0) and np.allclose(target[2], [-1.0, -1.0])


def test_a_missing_run_folder_is_one_error_line(tmp_path) -> None:
    """The RunError's message as the command's one `error:` line, exit status 2."""
    missing = tmp_path / "nothing"
    result = CliRunner().invoke(app, ["compare", str(missing), str(missing), "--probes"])
    assert result.exit_code == 2
    message = " ".join(result.output.split())
    assert message.startswith("error: ") and f"{missing}-0 is not a trained run" in message
    assert "blockmover train --out" in message
