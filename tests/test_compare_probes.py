"""scripts/compare_probes.py (issue 12): each k-fold run answers the probes of the worlds its
fold held out, every train-world probe once, and the paired difference is B - A."""

from __future__ import annotations

import importlib.util
import json
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import REPO

from blockmover.constants import BLOCK_LENGTH
from blockmover.data import load_split, split_folds
from blockmover.probes import SHIPPED, read_probes

sys.path.insert(0, str(REPO / "scripts"))  # compare_probes imports compare_runs
spec = importlib.util.spec_from_file_location(
    "compare_probes", REPO / "scripts" / "compare_probes.py"
)
assert spec is not None and spec.loader is not None
compare_probes = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_probes)


def test_kfold_runs_answer_their_held_out_worlds_and_the_difference_is_b_minus_a(
    data_dir, monkeypatch, capsys
) -> None:
    monkeypatch.setenv("BLOCKMOVER_DATA", str(data_dir))
    probes = {(p.instruction, str(p.world)): p for p in read_probes(SHIPPED)}
    asked: dict[str, list] = {}

    def fake_load(run: str):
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

    monkeypatch.setattr(compare_probes, "load", fake_load)
    monkeypatch.setattr(
        sys, "argv", ["compare_probes.py", "A", "B", "--folds", "4", "--seeds", "0"]
    )
    compare_probes.main()
    report = json.loads(capsys.readouterr().out)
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


def test_a_missing_run_folder_exits_with_its_message(tmp_path, monkeypatch) -> None:
    """The comparison scripts' entry point (`compare_runs.run`): the RunError's message as the
    exit message, no traceback."""
    missing = tmp_path / "nothing"
    monkeypatch.setattr(sys, "argv", ["compare_probes.py", str(missing), str(missing)])
    with pytest.raises(SystemExit) as exit_:
        compare_probes.run(compare_probes.main)
    message = str(exit_.value.code)
    assert message.startswith("error: ") and f"{missing}-0 is not a trained run" in message
    assert "blockmover train --out" in message
