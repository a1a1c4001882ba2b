"""The scene-grouped k-fold inside train and the weight average (docs/best.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from toys import TINY

from blockmover.checkpoint import LAST, load_weights
from blockmover.config import ConfigError, load_config
from blockmover.data import DataError, Example, load_split, split_examples, split_folds
from blockmover.evaluate import evaluate_members, load_runs
from blockmover.train import train


def _examples(scenes: list[str], per_scene: int = 3) -> list[Example]:
    world = np.zeros((2, 3))
    return [
        Example(scene, 0, note, "move it", world, 0, np.zeros(3))
        for scene in scenes
        for note in range(per_scene)
    ]


def test_folds_hold_out_whole_scenes_and_cover_every_scene_once() -> None:
    examples = _examples([f"scene_{i:02d}" for i in range(10)])
    held_out = []
    for fold in range(4):
        kept, held = split_folds(examples, 4, fold)
        assert len(kept) + len(held) == len(examples)
        assert not {ex.scene for ex in kept} & {ex.scene for ex in held}
        held_out += [ex.scene for ex in held]
    assert sorted(held_out) == sorted(ex.scene for ex in examples)  # each scene held out once
    assert [len(split_folds(examples, 4, f)[1]) for f in range(4)] == [9, 9, 6, 6]
    with pytest.raises(DataError, match="folds"):
        split_folds(examples, 11, 0)  # more folds than scenes


@pytest.mark.parametrize("overrides", [["train.folds=4", "train.fold=4"], ["train.folds=1"]])
def test_a_fold_outside_the_folds_is_refused_when_the_config_loads(overrides) -> None:
    with pytest.raises(ConfigError, match="train.fold"):
        load_config("full", overrides)


def test_heldout_is_only_a_split_of_k_fold_runs(data_dir) -> None:
    with pytest.raises(DataError, match="k-fold"):
        split_examples("heldout", [load_config("full")], data_dir)
    folded = load_config("full", ["train.folds=4", "train.fold=2"])
    other_fold = load_config("full", ["train.folds=4", "train.fold=3"])
    with pytest.raises(DataError, match="one fold"):
        split_examples("heldout", [folded, other_fold], data_dir)
    held = split_examples("heldout", [folded], data_dir)
    train_scenes = sorted({ex.scene for ex in load_split("train", data_dir)})
    assert {ex.scene for ex in held} == set(train_scenes[2::4])


@pytest.mark.slow
def test_weight_average_is_the_mean_of_the_epochs_weights_and_resumes(tmp_path, data_dir) -> None:
    """With `train.average_from: 1` the weights after epoch 2 are the mean of the plain run's
    weights after epochs 1 and 2; a run stopped after one epoch resumes to the same average; the
    held-out fold scored by `evaluate` is the fold the run logged."""
    settings = [*TINY, "train.batch_size=256", "train.folds=7", "train.fold=3"]

    def run(name: str, epochs: int, average_from: int = 0):
        cfg = load_config("full", [*settings, f"train.epochs={epochs}"])
        cfg.train.average_from = average_from
        train(cfg, tmp_path / name, data_dir, progress=False)
        return load_weights(tmp_path / name / LAST)[0]

    first = run("plain", 1)
    second = run("plain", 2)  # resumes the plain run for its second epoch
    run("averaged", 1, average_from=1)
    averaged = run("averaged", 2, average_from=1)  # resumed, with the average in its state
    assert averaged.keys() == first.keys()
    for key in first:
        if first[key].is_floating_point():
            torch.testing.assert_close(averaged[key], (first[key] + second[key]) / 2)

    lines = (tmp_path / "averaged" / "metrics.jsonl").read_text().splitlines()
    chosen = [row for row in map(json.loads, lines) if row["best"]][-1]
    result = evaluate_members(load_runs([tmp_path / "averaged"]), "heldout", data_dir)
    train_scenes = sorted({ex.scene for ex in load_split("train", data_dir)})
    assert {ex.scene for ex in result.examples} == set(train_scenes[3::7])  # not dev, not train
    assert result.metrics["source_acc"] == chosen["dev_source_acc"]
    assert result.metrics["target_mean"] == pytest.approx(chosen["dev_target_mean"], abs=1e-5)
