"""Issue 13's per-variant options, each off by default so that the paper's configs train as
before: the clip scope, each part's own epoch, the last-hidden context, the target read-out and
the vocabulary's minimum count."""

from __future__ import annotations

import json
from collections import Counter

import pytest
import torch
from toys import TINY, forward, tiny_config, toy_batch

from blockmover.checkpoint import BEST, LAST, load_weights
from blockmover.config import (
    ClipScope,
    LastHiddenContext,
    PartSelection,
    Selection,
    TargetReadout,
    load_config,
)
from blockmover.data import load_split, tokenize
from blockmover.evaluate import evaluate_members, load_runs
from blockmover.model import build_model
from blockmover.model.attention import LAST_HIDDEN_CONTEXTS, LastHiddenAttention, bilinear
from blockmover.model.output import (
    LOSS_READOUTS,
    TARGET_READOUTS,
    outputs_of,
    predicted_target,
    readout_of,
)
from blockmover.train import CLIP_SCOPES, PART_SCORES, PART_SELECTION, clip_gradients, train


def _set_gradients(groups: list[list[torch.nn.Parameter]], scales: list[float]) -> None:
    for group, scale in zip(groups, scales, strict=True):
        for param in group:
            param.grad = torch.full_like(param, scale)


def _norm(group: list[torch.nn.Parameter]) -> float:
    return torch.linalg.vector_norm(
        torch.cat([p.grad.flatten() for p in group if p.grad is not None])
    ).item()


@pytest.mark.parametrize("scope", list(CLIP_SCOPES))
def test_each_clip_scope_clips_one_norm_or_one_per_model(scope: ClipScope) -> None:
    """The source model's large gradient is clipped to the norm; under `joint` it also shrinks
    the target model's small one (the coupling of issue 13), under `per-model` it does not."""
    vocab, _ = toy_batch()
    cfg = tiny_config("non-joint", [f"train.clip_scope={scope}"])
    model = build_model(cfg.model, len(vocab))
    groups = model.clip_groups()
    assert len(groups) == 2 and all(groups)
    _set_gradients(groups, [1.0, 1e-4])
    large, small = _norm(groups[0]), _norm(groups[1])
    clip_gradients(model, cfg.train)
    if scope == ClipScope.JOINT:  # one factor for both: the joint norm becomes the clip
        factor = cfg.train.clip_norm / (large**2 + small**2) ** 0.5
        assert _norm(groups[0]) == pytest.approx(large * factor, rel=1e-4)
        assert _norm(groups[1]) == pytest.approx(small * factor, rel=1e-4) and factor < 0.2
    else:
        assert _norm(groups[0]) == pytest.approx(cfg.train.clip_norm, rel=1e-4)
        assert _norm(groups[1]) == pytest.approx(small, rel=1e-6)


def test_a_joint_model_has_one_clip_group_and_no_parts() -> None:
    vocab, _ = toy_batch()
    model = build_model(tiny_config("full").model, len(vocab))
    assert [len(g) for g in model.clip_groups()] == [len(list(model.encoder.lstm.parameters()))]  # type: ignore[attr-defined]
    assert model.parts() == {}
    assert PART_SELECTION[PartSelection.SEPARATE](model) == {}


@pytest.mark.parametrize("context", list(LAST_HIDDEN_CONTEXTS))
def test_every_last_hidden_context_scores_its_equation(context: LastHiddenContext) -> None:
    torch.manual_seed(0)
    attention = LastHiddenAttention(16, 8, context)
    hidden, last, blocks = torch.randn(2, 5, 16), torch.randn(2, 16), torch.randn(2, 4, 8)
    out = attention(hidden, torch.ones(2, 5, dtype=torch.bool), last, blocks)
    matrix = attention.attention_matrix
    if context == LastHiddenContext.PAPER:
        source, reference, sentence = last, attention.context(last), last
    else:
        roles = torch.tanh(attention.context(last)).view(2, 3, 16)
        source, reference, sentence = roles[:, 0], roles[:, 1], roles[:, 2]
    torch.testing.assert_close(out.source_scores, bilinear(blocks, matrix, source))
    torch.testing.assert_close(out.reference_scores, bilinear(blocks, matrix, reference))
    torch.testing.assert_close(out.sentence, sentence)
    assert not torch.allclose(out.source_scores, out.reference_scores)  # P(R) is not P(S)
    asked = attention(hidden, torch.ones(2, 5, dtype=torch.bool), last, blocks, ("reference",))
    assert asked.source_scores is None and asked.sentence is None


def test_the_paper_last_hidden_model_trains_through_the_shared_contract() -> None:
    vocab, batch = toy_batch()
    cfg = tiny_config("last-hidden", ["model.last_hidden_context=paper"])
    model = build_model(cfg.model, len(vocab))
    out = forward(model, batch)
    out.expected_target.sum().backward()
    context = model.attention.context  # type: ignore[attr-defined]
    assert context.weight.shape == (16, 16)  # only the reference's
    assert context.weight.grad is not None


def test_every_readout_and_each_losss_own() -> None:
    vocab, batch = toy_batch()
    model = build_model(tiny_config("sampling").model, len(vocab)).eval()
    out = forward(model, batch)
    for readout, read in TARGET_READOUTS.items():
        torch.testing.assert_close(outputs_of(out, readout)["target"], read(out))
    for loss, readout in LOSS_READOUTS.items():
        torch.testing.assert_close(predicted_target(out, loss), TARGET_READOUTS[readout](out))
    assert set(TARGET_READOUTS) == set(TargetReadout) - {TargetReadout.AUTO}
    sampling = load_config("sampling", ["loss.readout=auto"])  # the loss's own: r* + mu_o
    assert readout_of(sampling.loss) == TargetReadout.MOST_PROBABLE
    assert readout_of(load_config("full").loss) == TargetReadout.EXPECTATION
    chosen = load_config("sampling")  # the shipped config reads E[R] + mu_o (issue 13)
    assert readout_of(chosen.loss) == TargetReadout.EXPECTATION
    assert readout_of(load_config("sampling-vanilla").loss) == TargetReadout.EXPECTATION
    expected = outputs_of(out, readout_of(chosen.loss))["target"]
    torch.testing.assert_close(expected, out.expected_target)
    assert not torch.allclose(expected, outputs_of(out, readout_of(sampling.loss))["target"])


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "selection"), [("non-joint", Selection.COMBINED), ("bisk-rnn", Selection.DEV_LOSS)]
)
def test_separate_parts_keep_each_parts_best_epoch_through_a_resume(
    tmp_path, data_dir, name: str, selection: Selection
) -> None:
    """`best` holds the source model of its best source epoch and the target model of its best
    target epoch; a run stopped after two epochs resumes to the same `best`; `evaluate` of
    `best` gives each part's logged metrics of its own epoch."""
    settings = [*TINY, "train.batch_size=256", "train.part_selection=separate"]
    settings += ["train.clip_scope=per-model", f"train.selection={selection}"]
    snapshots: list[dict[str, torch.Tensor]] = []

    def run(folder: str, epochs: int, keep: bool = False) -> None:
        cfg = load_config(name, [*settings, f"train.epochs={epochs}"])
        snap = (
            (lambda row: snapshots.append(load_weights(tmp_path / folder / LAST)[0]))
            if keep
            else None
        )
        train(cfg, tmp_path / folder, data_dir, progress=False, on_epoch=snap)

    run("whole", 4, keep=True)
    run("resumed", 2)
    run("resumed", 4)
    rows = [json.loads(line) for line in (tmp_path / "whole" / "metrics.jsonl").open()]
    dev = [{k.removeprefix("dev_"): v for k, v in row.items()} for row in rows]
    epochs = {
        part: min(range(4), key=lambda e: score(dev[e], selection))
        for part, score in PART_SCORES.items()
    }
    assert rows[-1]["best_parts"] == epochs
    best, meta = load_weights(tmp_path / "whole" / BEST)
    assert meta["part_epochs"] == epochs
    prefixes = {
        "source": ("source_model.", "source_tower."),
        "target": ("target_model.", "target_tower."),
    }
    for key, value in best.items():
        part = next(p for p, names in prefixes.items() if key.startswith(names))
        torch.testing.assert_close(value, snapshots[epochs[part]][key], rtol=0, atol=0)
    resumed = load_weights(tmp_path / "resumed" / BEST)[0]
    assert all(torch.equal(resumed[k], best[k]) for k in best)

    scored = evaluate_members(load_runs([tmp_path / "whole"]), "dev", data_dir).metrics
    assert scored["source_acc"] == rows[epochs["source"]]["dev_source_acc"]
    assert scored["target_mean"] == pytest.approx(
        rows[epochs["target"]]["dev_target_mean"], abs=1e-5
    )


@pytest.mark.slow
def test_vocab_min_count_reads_rare_words_as_unknown(tmp_path, data_dir) -> None:
    cfg = load_config("full", [*TINY, "train.batch_size=512", "train.epochs=1"])
    cfg.train.vocab_min_count = 2
    train(cfg, tmp_path / "run", data_dir, progress=False)
    counts = Counter(t for ex in load_split("train", data_dir) for t in tokenize(ex.instruction))
    words = json.loads((tmp_path / "run" / "vocab.json").read_text())
    assert sorted(words) == sorted(w for w, c in counts.items() if c >= 2)  # <pad>, <unk> aside
    assert any(c == 1 for c in counts.values())  # some words did become unknown
