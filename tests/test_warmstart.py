"""`train.init_from`: a run that starts from another run's weights (`warmstart`, issue 27)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from toys import TINY, tiny_config

from blockmover.checkpoint import BEST, LAST, load_weights, save_weights
from blockmover.config import config_to_dict, load_config
from blockmover.data import Vocab
from blockmover.errors import TrainingError
from blockmover.model import build_model
from blockmover.train import train
from blockmover.warmstart import load_start, read_start, start_path, start_vocab

START_WORDS = ["block", "left", "zebra"]  # "zebra": in no training sentence


def write_start(path: Path, extra: list[str] | None = None, seed: int = 5) -> Path:
    """A tiny model's weights file, as a run's best.safetensors holds them."""
    cfg = tiny_config("full", extra)
    torch.manual_seed(seed)
    model = build_model(cfg.model, len(START_WORDS) + 2)
    meta = {"config": config_to_dict(cfg), "vocab": START_WORDS, "epoch": 3}
    save_weights(path, model, meta)
    return path


def test_the_start_keeps_its_words_and_its_tensors(tmp_path):
    start = read_start(str(write_start(tmp_path / "start.safetensors")), seed=0)
    vocab = start_vocab(start, ["move the left block right"], 1, Vocab([]).spelling)
    assert vocab.to_list() == [*START_WORDS, "move", "right", "the"]
    cfg = tiny_config("full")
    torch.manual_seed(0)
    fresh = build_model(cfg.model, len(vocab))
    torch.manual_seed(0)
    model = build_model(cfg.model, len(vocab))
    load_start(model, start)
    for name, tensor in model.state_dict().items():
        saved = start.state[name]
        if name.endswith("embedding.weight"):
            assert torch.equal(tensor[: len(saved)], saved)  # the start's words, at their ids
            assert torch.equal(tensor[len(saved) :], fresh.state_dict()[name][len(saved) :])
        else:
            assert torch.equal(tensor, saved), name
    words = "encoder.embedding.weight"  # the start was drawn with another seed than the run
    assert not torch.equal(model.state_dict()[words][:5], fresh.state_dict()[words][:5])


def test_a_run_from_a_start_records_it_and_resumes_only_from_the_same_file(tmp_path, data_dir):
    start = write_start(tmp_path / "start.safetensors")
    settings = [*TINY, "train.batch_size=512", "train.epochs=2", f"train.init_from={start}"]
    cfg = load_config("full", settings)

    def stop_after_first(row: dict) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "run", data_dir, progress=False, on_epoch=stop_after_first)
    made = json.loads((tmp_path / "run" / "provenance.json").read_text())["init_from"]
    assert made["path"] == str(start.resolve()) and made["epoch"] == 3
    assert made["config"] == "full" and len(made["sha256"]) == 64
    words = json.loads((tmp_path / "run" / "vocab.json").read_text())
    assert words[:3] == START_WORDS and len(words) > 100  # the blank train words appended
    train(cfg, tmp_path / "straight", data_dir, progress=False)
    train(cfg, tmp_path / "run", data_dir, progress=False)  # resumes from epoch 1
    straight = load_weights(tmp_path / "straight" / LAST)[0]
    resumed = load_weights(tmp_path / "run" / LAST)[0]
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)

    write_start(start, seed=6)  # the file changes under a run that has not finished
    longer = load_config("full", [*settings, "train.epochs=3"])
    with pytest.raises(TrainingError, match="started from other weights"):
        train(longer, tmp_path / "run", data_dir, progress=False)


def test_a_start_of_another_model_is_refused_by_name(tmp_path):
    start = read_start(str(write_start(tmp_path / "w.safetensors", ["model.hidden_dim=8"])), 0)
    model = build_model(tiny_config("full").model, len(START_WORDS) + 2)
    with pytest.raises(
        TrainingError,
        match=r"\(attention\.convs\.0\.weight is \(12, 8, 3\) there, \(12, 16, 3\) here\)",
    ):
        load_start(model, start)
    other = build_model(tiny_config("best").model, len(START_WORDS) + 2)
    with pytest.raises(TrainingError, match="not this config's model"):
        load_start(other, read_start(str(tmp_path / "w.safetensors"), 0))


def test_start_paths_say_what_to_give(tmp_path):
    run = tmp_path / "run-3"
    run.mkdir()
    write_start(run / BEST)
    assert start_path(str(tmp_path / "run-{seed}"), 3) == run / BEST
    with pytest.raises(TrainingError, match="no weights at"):
        start_path(str(tmp_path / "run-{seed}"), 4)
    with pytest.raises(TrainingError, match=r"ships no weights named 'nosuch' \(it ships: best"):
        start_path("shipped:nosuch", 0)
    with pytest.raises(TrainingError, match="it ships seeds 0, 1, 2, not seed 7"):
        start_path("shipped:labeled", 7)
    bare = tmp_path / "bare.safetensors"
    save_weights(bare, build_model(tiny_config("full").model, 5), {})
    with pytest.raises(TrainingError, match="no vocabulary"):
        read_start(str(bare), 0)


def test_the_shipped_labeled_weights_start_a_best_run():
    """The arm of docs/best.md's shared labeled pretraining: best's model is labeled's."""
    start = read_start("shipped:labeled", 1)
    assert start.record["config"] == "labeled" and start.record["seed"] == 1
    cfg = load_config("best", ["train.init_from=shipped:labeled", "train.data=blank"])
    vocab = start_vocab(start, ["put the block on the tower"], 1, cfg.model.label_spelling)
    assert vocab.to_list()[: len(start.words)] == start.words
    model = build_model(cfg.model, len(vocab))
    load_start(model, start)
    name = "encoder.embedding.weight"
    assert torch.equal(model.state_dict()[name][: len(start.words) + 2], start.state[name])
