"""The levers beyond the paper: mirror augmentation, gold references and their loss, relational
features, the probe set, the reference diagnostic and the shipped weights."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from blockmover.augment import VerticalMirror
from blockmover.constants import BLOCK_LENGTH, TABLE_Y
from blockmover.data import PAD, UNK, Batch, mirror_table, vertical_mirror_table
from blockmover.features import gold_references, relational_features
from blockmover.losses import reference_loss
from blockmover.model.output import ModelOutput
from blockmover.probes import build_probes, probes_of_world
from blockmover.train import mirror_batch

L = BLOCK_LENGTH


def test_mirror_table_swaps_left_right_and_compass_words_only() -> None:
    words = [
        "<pad>",
        "<unk>",
        "left",
        "right",
        "leftmost",
        "rightmost",
        "lowest",
        "northwest",
        "northeast",
        "west",
        "east",
        "leftward",
        "block",
    ]
    table = mirror_table(words)
    mirrored = dict(zip(words, (words[i] for i in table), strict=True))
    assert mirrored["left"] == "right" and mirrored["rightmost"] == "leftmost"
    assert mirrored["northwest"] == "northeast" and mirrored["west"] == "east"
    assert mirrored["lowest"] == "lowest"  # "west" inside a word is not a compass word
    assert mirrored["block"] == "block"
    assert table[words.index("leftward")] == UNK  # "rightward" is not in the vocabulary


def _batch(world: list[list[float]], target: list[float], source: int, words: list[int]) -> Batch:
    return Batch(
        words=torch.tensor([words]),
        lengths=torch.tensor([len(words)]),
        world=torch.tensor([world]),
        block_mask=torch.ones(1, len(world), dtype=torch.bool),
        source=torch.tensor([source]),
        target=torch.tensor([target]),
    )


def test_mirror_batch_negates_x_and_swaps_words_where_flipped() -> None:
    words = ["<pad>", "<unk>", "left", "right", "of"]
    ids = torch.tensor(mirror_table(words))
    batch = _batch([[0.3, TABLE_Y, 0.2], [-0.1, TABLE_Y, 0.0]], [0.1, TABLE_Y, 0.5], 0, [2, 4])
    flipped = mirror_batch(batch, ids, 1.0, torch.Generator().manual_seed(0))
    assert flipped.words.tolist() == [[3, 4]]
    assert torch.allclose(flipped.world[..., 0], -batch.world[..., 0])
    assert torch.equal(flipped.world[..., 1:], batch.world[..., 1:])
    assert torch.allclose(flipped.target, torch.tensor([[-0.1, TABLE_Y, 0.5]]))
    kept = mirror_batch(batch, ids, 0.0, torch.Generator().manual_seed(0))
    assert torch.equal(kept.world, batch.world) and torch.equal(kept.words, batch.words)


def test_vertical_mirror_table_swaps_the_boards_two_directions_of_z() -> None:
    words = ["<pad>", "<unk>", "up", "down", "above", "below", "northwest", "southwest"]
    words += ["north", "nor", "beneath", "pick", "lined", "left", "block", "upper"]
    table, keeps_up = vertical_mirror_table(words)
    mirrored = dict(zip(words, (words[i] for i in table), strict=True))
    assert mirrored["up"] == "down" and mirrored["below"] == "above"
    assert mirrored["northwest"] == "southwest" and mirrored["southwest"] == "northwest"
    assert mirrored["beneath"] == "above"  # one way: "above" mirrors to "below"
    assert mirrored["nor"] == "nor" and mirrored["left"] == "left" and mirrored["block"] == "block"
    assert table[words.index("north")] == UNK  # "south" is not in the vocabulary
    assert table[words.index("upper")] == UNK  # nor is "lower"
    assert [w for w, keep in zip(words, keeps_up, strict=True) if keep] == ["pick", "lined"]


def _labeled(batch: Batch, labeled: list[bool]) -> Batch:
    """`batch` with a one-word label on every block of the rows marked labeled."""
    count = batch.world.shape[1]
    labels = torch.tensor([[[7] if row else [PAD]] * count for row in labeled])  # (B, N, 1)
    return Batch(**{**batch.__dict__, "labels": labels})


def test_vertical_mirror_flips_z_of_labeled_examples_and_keeps_pick_up() -> None:
    words = ["<pad>", "<unk>", "pick", "up", "above", "below", "of", "down"]
    mirror = VerticalMirror.of(words)
    world = [[0.3, 0.1, 0.2], [-0.1, 0.1, -0.5]]
    one = _batch(world, [0.1, 0.1, 0.5], 0, [2, 3, 4, 6, 3])  # "pick up above of up"
    two = _batch(world, [0.1, 0.1, 0.5], 1, [4, 6, 5, 6, 0])  # "above of below of"
    batch = Batch(
        **{
            k: torch.cat([getattr(one, k), getattr(two, k)])
            for k in ("words", "lengths", "world", "block_mask", "source", "target")
        }
    )
    flipped = mirror(_labeled(batch, [True, False]), 1.0, torch.Generator().manual_seed(0))
    assert flipped.words.tolist() == [[2, 3, 5, 6, 7], [4, 6, 5, 6, 0]]  # row 1 is blank
    assert torch.allclose(flipped.world[0, :, 2], -batch.world[0, :, 2])
    assert torch.equal(flipped.world[0, :, :2], batch.world[0, :, :2])
    assert torch.equal(flipped.world[1], batch.world[1]) and torch.equal(
        flipped.target[1], batch.target[1]
    )
    assert torch.allclose(flipped.target[0], torch.tensor([0.1, 0.1, -0.5]))
    assert mirror(batch, 1.0, torch.Generator()).words is batch.words  # a blank batch: as it is
    kept = mirror(_labeled(batch, [True, True]), 0.0, torch.Generator().manual_seed(0))
    assert torch.equal(kept.world, batch.world) and torch.equal(kept.words, batch.words)


def test_a_training_epoch_calls_the_vertical_mirror_with_its_probability() -> None:
    """`train.mirror_vertical` reaches the training step: each batch goes through the mirror
    with the config's probability, and the step trains on what it returns."""
    from toys import tiny_config, toy_batch, toy_epoch

    calls: list[tuple[float, Batch, Batch]] = []

    class Spy(VerticalMirror):
        def __call__(self, batch: Batch, p: float, generator: torch.Generator) -> Batch:
            out = super().__call__(batch, p, generator)
            calls.append((p, batch, out))
            return out

    vocab, batch = toy_batch(8, labeled=True)
    cfg = tiny_config("full", ["train.mirror_vertical=1.0", "train.batch_size=4"])
    toy_epoch(cfg, vocab, batch, vertical=Spy.of(vocab.words))
    assert len(calls) == 2 and all(p == 1.0 for p, _, _ in calls)
    for _, given, returned in calls:
        assert torch.allclose(returned.target[:, 2], -given.target[:, 2])


def test_gold_references_are_the_blocks_the_target_touches_never_the_source() -> None:
    world = [[0.0, TABLE_Y, 0.0], [3 * L, TABLE_Y, 0.0], [-3 * L, TABLE_Y, 3 * L]]
    on_top_of_1 = [3 * L, TABLE_Y + L, 0.0]
    gold = gold_references(*_tensors(world, on_top_of_1, source=0))
    assert gold.tolist() == [[False, True, False]]
    beside_2 = [-3 * L + L, TABLE_Y, 3 * L]  # right of block 2
    assert gold_references(*_tensors(world, beside_2, source=0)).tolist() == [[False, False, True]]
    nowhere = [2 * L, TABLE_Y, 2 * L]
    assert not gold_references(*_tensors(world, nowhere, source=0)).any()
    # the source's old place is never a reference, even when the target is next to it
    assert not gold_references(*_tensors(world, [L, TABLE_Y, 0.0], source=0))[0, 0]


def _tensors(world, target, source):
    return (
        torch.tensor([world]),
        torch.tensor([target]),
        torch.tensor([source]),
        torch.ones(1, len(world), dtype=torch.bool),
    )


def _output(reference_logits: torch.Tensor) -> ModelOutput:
    n = reference_logits.shape[1]
    return ModelOutput(
        source_logits=torch.zeros_like(reference_logits),
        reference_logits=reference_logits,
        offset_mean=torch.zeros(len(reference_logits), 3),
        block_positions=torch.zeros(len(reference_logits), n, 3),
        offset_sentence=None,
    )


def test_reference_loss_rewards_mass_on_the_gold_blocks_and_ignores_rows_without() -> None:
    gold = torch.tensor([[False, True, False], [False, False, False]])
    right = reference_loss(_output(torch.tensor([[0.0, 5.0, 0.0], [9.0, 0.0, 0.0]])), gold)
    wrong = reference_loss(_output(torch.tensor([[5.0, 0.0, 0.0], [0.0, 0.0, 9.0]])), gold)
    assert 0 < right < wrong
    expected = -torch.log_softmax(torch.tensor([5.0, 0.0, 0.0]), 0)[1]
    assert torch.isclose(wrong, expected)  # the row without a gold reference adds nothing
    none = reference_loss(_output(torch.randn(2, 3, requires_grad=True)), torch.zeros(2, 3).bool())
    assert none.item() == 0.0
    none.backward()  # still part of the graph


def test_relational_features_rank_blocks_and_count_columns() -> None:
    world = torch.tensor(
        [
            [
                [-2 * L, TABLE_Y, 0.0],
                [0.0, TABLE_Y, 0.0],
                [0.0, TABLE_Y + L, 0.0],
                [2 * L, TABLE_Y, L],
            ]
        ]
    )
    feats = relational_features(world, torch.ones(1, 4, dtype=torch.bool))[0]  # (4, 7)
    rank_x, rank_z, level, column, top = (
        feats[:, 0],
        feats[:, 1],
        feats[:, 2],
        feats[:, 3],
        feats[:, 4],
    )
    assert rank_x.tolist() == pytest.approx([0.0, 1 / 3, 1 / 3, 1.0])
    assert rank_z[3] == 1.0
    assert level.tolist() == [0.0, 0.0, 1.0, 0.0]
    assert column.tolist() == [1.0, 2.0, 2.0, 1.0]
    assert top.tolist() == [1.0, 0.0, 1.0, 1.0]


def test_count_features_say_the_probes_second_from_an_edge() -> None:
    from blockmover.features import COUNT_CLASSES, count_features
    from blockmover.probes import _clear

    rng = np.random.default_rng(5)
    for _ in range(20):
        n = int(rng.integers(4, 9))
        world = np.c_[rng.uniform(-5, 5, n) * L, np.full(n, TABLE_Y), rng.uniform(-5, 5, n) * L]
        # A stack: block 0 is covered, and the last block is not on the table.
        world[-1] = world[0] + [0.0, L, 0.0]
        padded = np.r_[world, np.zeros((2, 3))]  # two padding blocks
        mask = torch.tensor([[True] * n + [False, False]])
        feats = count_features(torch.tensor(padded[None]), mask)[0]  # (N + 2, 16)
        assert feats[n:].abs().sum() == 0 and torch.all(feats[:n].sum(-1) == 4)
        counts = feats[:n].view(n, 4, COUNT_CLASSES).argmax(-1).numpy()  # (n, 4): -x, +x, -z, +z
        clear = _clear(world) & (world[:, 1] < L)
        for i in range(n):
            for d, (axis, sign) in enumerate(((0, -1), (0, 1), (2, -1), (2, 1))):
                beyond = clear & (sign * (world[:, axis] - world[i, axis]) > 0.5 * L)
                assert counts[i, d] == min(beyond.sum(), COUNT_CLASSES - 1)
        for p in probes_of_world("train", "toy", 0, world, rng):
            src = p.kind.split("|")[0]
            if src in ("second-left", "leftmost"):
                assert counts[p.source, 0] == (src == "second-left")


def test_relational_features_ignore_padding() -> None:
    world = torch.tensor([[[-2 * L, TABLE_Y, 0.0], [2 * L, TABLE_Y, 0.0], [0.0, 0.0, 0.0]]])
    mask = torch.tensor([[True, True, False]])
    feats = relational_features(world, mask)[0]
    assert feats[:, 0].tolist() == [0.0, 1.0, 0.0]  # the padded block counts nowhere
    assert torch.equal(feats[2], torch.zeros(7))


def test_probes_answers_follow_from_the_geometry() -> None:
    world = np.array(
        [
            [-4 * L, TABLE_Y, 0.0],
            [0.0, TABLE_Y, 0.2 * L],
            [4 * L, TABLE_Y, -4 * L],
            [2 * L, TABLE_Y, 4 * L],
        ]
    )
    probes = list(probes_of_world("train", "toy", 0, world, np.random.default_rng(0)))
    by_text = {p.instruction: p for p in probes}
    p = by_text["move the leftmost block on top of the block nearest the centre"]
    assert p.source == 0 and np.allclose(p.target, world[1] + [0, L, 0], atol=1e-4)
    p = by_text["move the rightmost block to the left of the block closest to the top"]
    assert p.source == 2 and np.allclose(p.target, world[3] - [L, 0, 0], atol=1e-4)
    for p in probes:  # never the source as reference; the target cell is free
        others = np.delete(world, p.source, axis=0)
        assert np.linalg.norm(others - np.asarray(p.target), axis=1).min() > 0.5 * L


def test_extended_grammar_describes_rows_and_the_boards_above_and_below() -> None:
    from blockmover.config import SyntheticGrammar
    from blockmover.probes import GRAMMARS

    top, bottom = 3 * L, -3 * L
    world = np.array(
        [
            [-3 * L, TABLE_Y, top],  # 0: the leftmost block of the top row
            [0.0, TABLE_Y, top + 0.1 * L],
            [3 * L, TABLE_Y, top],  # 2: the rightmost of the top row
            [-2 * L, TABLE_Y, bottom],  # 3: the leftmost of the bottom row
            [2.5 * L, TABLE_Y, bottom - 0.2 * L],  # 4: the rightmost of the bottom row
        ]
    )
    grammar = GRAMMARS[SyntheticGrammar.EXTENDED]
    probes = list(
        probes_of_world("train", "toy", 0, world, np.random.default_rng(0), True, grammar)
    )
    sources = {p.kind.split("|")[0]: p.source for p in probes}
    assert sources["left-top-row"] == 0 and sources["right-top-row"] == 2
    assert sources["left-bottom-row"] == 3 and sources["right-bottom-row"] == 4
    assert sources["left-second-top-row"] == 3  # two rows: the second from the top is the bottom
    for p in probes:
        src, rel, ref = p.kind.split("|")
        reference = sources[ref]
        offset = {"above": [0, 0, L], "below": [0, 0, -L], "on": [0, L, 0]}.get(rel)
        if offset is not None:
            assert np.allclose(p.target, world[reference] + offset, atol=1e-4), p.instruction
        assert p.source != reference
        others = np.delete(world, p.source, axis=0)
        assert np.linalg.norm(others - np.asarray(p.target), axis=1).min() > 0.5 * L
    assert {"above", "below", "left", "right", "on"} <= {p.kind.split("|")[1] for p in probes}
    # Half a block between two blocks' z: which row each is in is unclear, so no row is named.
    unclear = world.copy()
    unclear[1, 2] = top - 0.5 * L
    found = probes_of_world("train", "toy", 0, unclear, np.random.default_rng(0), True, grammar)
    assert not any("row" in p.kind for p in found)


def test_the_extended_grammar_keeps_every_base_phrasing_and_the_base_draws() -> None:
    from blockmover.config import SyntheticGrammar
    from blockmover.probes import GRAMMARS

    base, extended = GRAMMARS[SyntheticGrammar.BASE], GRAMMARS[SyntheticGrammar.EXTENDED]
    assert set(base.templates) <= set(extended.templates)
    for mine, theirs in (
        (base.descriptors, extended.descriptors),
        (base.relations, extended.relations),
    ):
        for name, (phrases, _) in mine.items():
            assert theirs[name][0][: len(phrases)] == phrases, name
    world = np.array([[-4 * L, TABLE_Y, 0.0], [0.0, TABLE_Y, 3 * L], [4 * L, TABLE_Y, -4 * L]])
    default = [
        p.instruction
        for p in probes_of_world("train", "t", 0, world, np.random.default_rng(3), False)
    ]
    named = probes_of_world("train", "t", 0, world, np.random.default_rng(3), False, base)
    assert default == [p.instruction for p in named]  # base is the default grammar


def test_drawn_probe_phrasings_are_one_rng_choice_per_draw_in_sentence_order() -> None:
    """`probes_of_world` draws every phrasing of a world in one rng.integers call (for the
    trainer's start-up); the synthetic sentences `best` trains on must stay the ones that
    one rng.choice per draw (template, source, relation, reference) gave."""
    from blockmover.probes import DESCRIPTORS, RELATIONS, TEMPLATES, _reference

    rng = np.random.default_rng(1)
    worlds = [
        np.c_[rng.uniform(-5, 5, 6) * L, np.full(6, TABLE_Y), rng.uniform(-5, 5, 6) * L]
        for _ in range(6)
    ]
    drawn, reference = np.random.default_rng(7), np.random.default_rng(7)
    for world in worlds:
        probes = list(probes_of_world("train", "toy", 0, world, drawn, canonical=False))
        plain = list(probes_of_world("train", "toy", 0, world, drawn, canonical=True))
        assert [p.kind for p in probes] == [p.kind for p in plain] and probes
        for p in probes:
            src, rel, ref = p.kind.split("|")
            template = str(reference.choice(TEMPLATES))
            s = str(reference.choice(DESCRIPTORS[src][0]))
            r = str(reference.choice(RELATIONS[rel][0]))
            t = str(reference.choice(DESCRIPTORS[ref][0]))
            assert p.instruction == template.format(s=s, r=r, t=_reference(t))
    assert drawn.random() == reference.random()  # and the stream is where it was


def test_probes_skip_ambiguous_descriptions_and_refuse_test_worlds() -> None:
    tied = np.array(
        [[-4 * L, TABLE_Y, 0.0], [-4 * L + 0.1 * L, TABLE_Y, 3 * L], [4 * L, TABLE_Y, 0.0]]
    )
    probes = list(probes_of_world("train", "toy", 0, tied, np.random.default_rng(0)))
    assert not any(p.kind.startswith("leftmost|") for p in probes)  # two blocks tie for it
    with pytest.raises(ValueError, match="test"):
        build_probes({"test": [("s", 0, tied)]})


def test_shipped_probe_file_is_from_train_and_dev_worlds_only() -> None:
    from blockmover.probes import SHIPPED, read_probes

    probes = read_probes(SHIPPED)
    assert len(probes) > 500
    assert {p.split for p in probes} == {"train", "dev"}


@pytest.mark.parametrize("careful", [False, True])
def test_paraphrased_probes_ask_in_words_no_training_grammar_has(careful: bool) -> None:
    from blockmover import probes as P

    paraphrased = P.CAREFUL_PARAPHRASED if careful else P.PARAPHRASED
    file = P.CAREFUL_PARAPHRASED_FILE if careful else P.PARAPHRASED_FILE
    for grammar in P.GRAMMARS.values():
        assert not set(paraphrased.templates) & set(grammar.templates)
        for mine, theirs in (
            (paraphrased.descriptors, grammar.descriptors),
            (paraphrased.relations, grammar.relations),
            (paraphrased.neighbours, grammar.neighbours),
            (paraphrased.references, {k: (v,) for k, v in grammar.references.items()}),
        ):
            for name, entry in mine.items():
                phrases = entry if isinstance(entry[0], str) else entry[0]
                assert not set(phrases) & set(theirs.get(name, ((),))[0]), name
    probes = P.read_probes(file)
    assert len(probes) > 500 and {p.split for p in probes} == {"train", "dev"}
    assert {p.kind.split("|")[1] for p in probes} == set(paraphrased.relations)
    if careful:  # the careful file's kinds of question, in other words
        assert list(paraphrased.descriptors) == list(P.CAREFUL.descriptors)
        plain = {p.instruction for p in P.read_probes(P.CAREFUL_FILE)}
        assert not {p.instruction for p in probes} & plain


@pytest.mark.parametrize("name", ["best", "labeled"])
def test_shipped_weights_hold_the_config_of_their_name(name: str) -> None:
    """Each shipped member was trained with the config it is named after, as
    scripts/ship_weights.py checks when it ships them (name, seed and thread count aside): a
    config changed without shipping new weights fails here. The members of one model are of
    different seeds, stored as `seed-S` in seed order, and share one vocabulary."""
    import runpy

    from blockmover.checkpoint import load_weights
    from blockmover.config import config_from_dict, config_to_dict, load_config
    from blockmover.predict import BEST, shipped_runs

    members = shipped_runs("blank" if name == "best" else "labeled")
    script = Path(__file__).resolve().parents[1] / "scripts" / "ship_weights.py"
    comparable = runpy.run_path(str(script))["_comparable"]  # the check it ships by
    metas = [load_weights(folder / BEST)[1] for folder in members]
    for meta in metas:
        config = config_to_dict(config_from_dict(meta["config"]))
        assert comparable(config) == comparable(config_to_dict(load_config(name)))
    seeds = [meta["config"]["seed"] for meta in metas]
    assert (
        [f.name for f in members]
        == [f"seed-{s}" for s in seeds]
        == sorted((f"seed-{s}" for s in seeds), key=lambda n: int(n[5:]))
    )
    assert len(set(seeds)) == len(seeds)
    assert all(meta["vocab"] == metas[0]["vocab"] for meta in metas)


def test_the_shipped_models_are_three_seeds_as_one() -> None:
    """`best` v14 is seeds 0, 1 and 2 of its config, their ensemble (docs/best.md), and
    `labeled` three seeds of its config (docs/labeled.md)."""
    from blockmover.predict import shipped_runs

    for dataset, name in (("blank", "best"), ("labeled", "labeled")):
        members = shipped_runs(dataset)
        assert [f.name for f in members] == ["seed-0", "seed-1", "seed-2"]
        assert {f.parent.name for f in members} == {name}


def test_an_install_without_shipped_weights_says_what_to_give(tmp_path, monkeypatch) -> None:
    """No member under `weights/`: one RunError that names the missing file and what to do; an
    install with `best` but no `labeled` reads labeled worlds with `best`."""
    from importlib import resources

    from blockmover import predict
    from blockmover.errors import RunError

    monkeypatch.setattr(resources, "files", lambda package: tmp_path)
    with pytest.raises(RunError, match=r"no shipped weights .*seed-0.* give a run folder"):
        predict.shipped_runs()
    for seed in (2, 10):  # seed order, not name order
        (tmp_path / "weights" / "best" / f"seed-{seed}").mkdir(parents=True)
        (tmp_path / "weights" / "best" / f"seed-{seed}" / predict.BEST).write_bytes(b"")
    (tmp_path / "weights" / "best" / "seed-3").mkdir()  # no weights in it: not a member
    (tmp_path / "weights" / "best" / "seed-x").mkdir()  # not a seed: not a member
    (tmp_path / "weights" / "best" / "seed-x" / predict.BEST).write_bytes(b"")
    assert [f.name for f in predict.shipped_runs()] == ["seed-2", "seed-10"]
    assert predict.shipped_runs("labeled") == predict.shipped_runs()


@pytest.mark.slow
def test_shipped_weights_reproduce_their_recorded_dev_metrics(data_dir) -> None:
    """The shipped model (every member, as one) scores on blank dev what each member recorded
    as `dev_metrics`; its first member alone scores its `member_dev_metrics`."""
    from blockmover.checkpoint import load_weights
    from blockmover.evaluate import evaluate_members, load_runs
    from blockmover.predict import BEST, shipped_runs

    members = shipped_runs()
    metas = [load_weights(folder / BEST)[1] for folder in members]
    together = evaluate_members(load_runs([]), "dev", data_dir).metrics
    alone = evaluate_members(load_runs(members[:1]), "dev", data_dir).metrics
    checks = [(together, meta["dev_metrics"]) for meta in metas]
    for metrics, recorded in [*checks, (alone, metas[0]["member_dev_metrics"])]:
        assert metrics["source_acc"] == recorded["source_acc"]
        for key in ("source_mean", "source_median", "target_mean", "target_median"):
            assert abs(metrics[key] - recorded[key]) < 1e-4, key
    assert all(meta["config"]["name"] == "best" for meta in metas)
    assert together != alone  # the ensemble is not its first member


@pytest.mark.slow
def test_shipped_labeled_weights_answer_labeled_worlds_with_their_recorded_metrics(
    data_dir, tmp_path
) -> None:
    """The labeled weights ship beside `best`; with no run folder, `predict --dataset labeled`
    writes their predictions, which score (from the JSONL) what they recorded on labeled dev."""
    import runpy

    from typer.testing import CliRunner

    from blockmover.checkpoint import load_weights
    from blockmover.cli import app
    from blockmover.predict import BEST, shipped_runs

    folders = shipped_runs("labeled")
    assert not set(folders) & set(shipped_runs("blank"))
    assert all(folder.parent.name == "labeled" for folder in folders)
    metas = [load_weights(folder / BEST)[1] for folder in folders]
    for meta in metas:
        assert meta["config"]["name"] == "labeled" and meta["config"]["train"]["data"] == "labeled"
        assert meta["dev_metrics"] == metas[0]["dev_metrics"]  # the members' one model's
    recorded = metas[0]["dev_metrics"]
    out = tmp_path / "preds.jsonl"
    args = ["predict", "--dataset", "labeled", "--split", "dev", "--output", str(out)]
    result = CliRunner().invoke(app, [*args, "--data-dir", str(data_dir)])
    assert result.exit_code == 0, result.output
    script = Path(__file__).resolve().parents[1] / "scripts" / "score_predictions.py"
    scored = runpy.run_path(str(script))["score"](str(out))
    assert scored["instructions"] == 1719 and scored["source_acc"] == recorded["source_acc"]
    for key in ("target_mean", "target_median"):
        assert abs(scored[key] - recorded[key]) < 1e-4, key


@pytest.mark.slow
def test_evaluate_reports_reference_accuracy(data_dir, capsys) -> None:
    from typer.testing import CliRunner

    from blockmover.cli import app

    result = CliRunner().invoke(app, ["evaluate", "--split", "dev", "--data-dir", str(data_dir)])
    assert result.exit_code == 0, result.output
    last = json.loads(result.output.strip().splitlines()[-1])
    assert 0.0 <= last["reference_acc"] <= 1.0
    assert last["reference_n"] == 180  # dev: 180 of 360 instructions have a gold reference


def test_probe_command_scores_a_probe_file_with_the_shipped_weights(tmp_path) -> None:
    from typer.testing import CliRunner

    from blockmover.cli import app
    from blockmover.probes import SHIPPED, read_probes, write_probes

    probes = [p for p in read_probes(SHIPPED) if p.split == "dev"][:6]
    path = tmp_path / "probes.jsonl"
    write_probes(probes, path)
    result = CliRunner().invoke(app, ["probe", "--file", str(path)])
    assert result.exit_code == 0, result.output
    scores = json.loads(result.output.strip().splitlines()[-1])["dev"]
    assert scores["n"] == 6 and 0.0 <= scores["source_acc"] <= 1.0 and scores["target_mean"] > 0
    (tmp_path / "bad.jsonl").write_text("not json\n")
    bad = CliRunner().invoke(app, ["probe", "--file", str(tmp_path / "bad.jsonl")])
    assert bad.exit_code == 2 and "not a probe file" in bad.output
    both = CliRunner().invoke(app, ["probe", "--file", str(path), "--paraphrased"])
    assert both.exit_code == 2 and "not both" in both.output


def test_probe_command_picks_each_shipped_file_by_its_flags(tmp_path, monkeypatch) -> None:
    from typer.testing import CliRunner

    from blockmover import probes as P
    from blockmover.cli import app

    names = ("SHIPPED", "PARAPHRASED_FILE", "CAREFUL_FILE", "CAREFUL_PARAPHRASED_FILE")
    for n, name in enumerate(names):  # each file shortened to its first n + 1 dev probes
        path = tmp_path / f"{name}.jsonl"
        P.write_probes(
            [p for p in P.read_probes(getattr(P, name)) if p.split == "dev"][: n + 1], path
        )
        monkeypatch.setattr(P, name, path)
    for n, flags in enumerate(
        ([], ["--paraphrased"], ["--careful"], ["--careful", "--paraphrased"])
    ):
        result = CliRunner().invoke(app, ["probe", *flags])
        assert result.exit_code == 0, result.output
        assert json.loads(result.output.strip().splitlines()[-1])["dev"]["n"] == n + 1, flags


@pytest.mark.slow
def test_predict_without_a_run_folder_scores_the_recorded_metrics_from_the_jsonl(
    data_dir, tmp_path
) -> None:
    import runpy

    from typer.testing import CliRunner

    from blockmover.checkpoint import load_weights
    from blockmover.cli import app
    from blockmover.predict import BEST, shipped_runs

    out = tmp_path / "preds.jsonl"
    args = ["predict", "--split", "dev", "--output", str(out), "--data-dir", str(data_dir)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    script = Path(__file__).resolve().parents[1] / "scripts" / "score_predictions.py"
    scored = runpy.run_path(str(script))["score"](str(out))
    recorded = load_weights(shipped_runs()[0] / BEST)[1]["dev_metrics"]
    assert scored["instructions"] == 360 and scored["source_acc"] == recorded["source_acc"]
    for key in ("target_mean", "target_median"):
        assert abs(scored[key] - recorded[key]) < 1e-4, key


def test_the_package_level_load_takes_no_argument_and_uses_the_shipped_weights() -> None:
    import blockmover

    world = [[0.0, 0.1, 0.0], [0.3, 0.1, 0.0], [-0.3, 0.1, 0.2]]
    answer = blockmover.load().predict(world, "move the leftmost block to the right of the others")
    assert 0 <= answer.source < len(world) and len(answer.target) == 3


def test_the_package_level_load_reads_labeled_worlds_with_the_labeled_weights() -> None:
    import blockmover

    world = [[0.0, 0.1, 0.0], [0.5, 0.1, 0.0], [-0.5, 0.1, 0.5]]
    mover = blockmover.load()
    answer = mover.predict(world, "move block 3 to the left of block 1", labels=["1", "2", "3"])
    assert answer.source == 2 and answer.labels == ["1", "2", "3"]
    assert mover.members[0].config.name == "best"
    assert mover.for_labeled_worlds().members[0].config.name == "labeled"


def test_a_model_with_count_features_reads_them_and_trains_through_them() -> None:
    from toys import forward, tiny_config, toy_batch

    from blockmover.model import build_model

    vocab, batch = toy_batch()
    model = build_model(tiny_config("best", ["model.count_features=true"]).model, len(vocab))
    plain = build_model(tiny_config("best").model, len(vocab))
    linear = model.block_encoder.linear  # type: ignore[attr-defined]
    assert linear.in_features == plain.block_encoder.linear.in_features + 16  # type: ignore[attr-defined]
    forward(model, batch).source_logits.logsumexp(-1).sum().backward()
    assert linear.weight.grad is not None and linear.weight.grad[:, -16:].abs().sum() > 0


def _einsum_relation_layer(layer, blocks, block_mask, relations, hidden, word_mask):
    """RelationLayer.forward written with one einsum per product of heads (its first form)."""

    def split(x):
        return x.view(*x.shape[:-1], layer.heads, layer.head_dim)

    scale = layer.head_dim**-0.5
    query = split(layer.word_query(layer.norm_words(blocks)))
    key, value = (split(t) for t in layer.word_key_value(hidden).chunk(2, dim=-1))
    logits = torch.einsum("bnhd,blhd->bhnl", query, key) * scale
    logits = logits.masked_fill(~word_mask[:, None, None, :], float("-inf"))
    read = torch.einsum("bhnl,blhd->bnhd", torch.softmax(logits, -1), value).flatten(2)
    blocks = blocks + layer.dropout(layer.word_out(read))
    parts = layer.query_key_value(layer.norm_blocks(blocks)).chunk(3, dim=-1)
    query, key, value = (split(t) for t in parts)
    logits = torch.einsum("bihd,bjhd->bhij", query, key) * scale
    logits = logits + layer.relation_bias(relations).permute(0, 3, 1, 2)
    weights = torch.softmax(logits.masked_fill(~block_mask[:, None, None, :], float("-inf")), -1)
    read = torch.einsum("bhij,bjhd->bihd", weights, value)
    read = read + torch.einsum("bhij,bijhd->bihd", weights, split(layer.relation_value(relations)))
    blocks = blocks + layer.dropout(layer.block_out(read.flatten(2)))
    return blocks + layer.dropout(layer.ffn(layer.norm_ffn(blocks)))


@pytest.mark.parametrize("batch, blocks, words", [(6, 20, 25), (1, 7, 9)])
def test_relation_layer_is_its_einsums_bit_for_bit(batch, blocks, words) -> None:
    """The heads as batched matrix products give the einsums' values and gradients exactly,
    dropout included (same seed), so `best` trains as it did before the rewrite."""
    from blockmover.model.relational import RelationLayer, pairwise_relations

    torch.manual_seed(0)
    layer = RelationLayer(64, 256, 4, dropout=0.1)
    state = torch.rand(batch, blocks, 64, requires_grad=True)
    hidden = torch.randn(batch, words, 256, requires_grad=True)
    relations = pairwise_relations(torch.randn(batch, blocks, 3) * 0.3)
    block_mask = torch.arange(blocks) < blocks - 2
    word_mask = torch.arange(words) < words - 3
    block_mask, word_mask = block_mask.expand(batch, -1), word_mask.expand(batch, -1)
    found = []
    for forward in (layer, functools.partial(_einsum_relation_layer, layer)):
        torch.manual_seed(1)
        out = forward(state, block_mask, relations, hidden, word_mask)
        found.append([out, *torch.autograd.grad(out.sum(), [state, hidden, *layer.parameters()])])
    assert all(torch.equal(a, b) for a, b in zip(*found, strict=True))


def test_the_careful_grammar_reads_stack_tops_corners_neighbours_and_two_spaces() -> None:
    """A careful reader's grammar: "the leftmost block" is the top of the leftmost stack, a
    block may be named through its neighbour, targets beside a block stand on the table, one
    and two spaces away, and every move moves its block."""
    from blockmover.config import SyntheticGrammar
    from blockmover.probes import GRAMMARS

    world = np.array(
        [
            [-4 * L, TABLE_Y, 3 * L],  # 0: under 1
            [-4 * L, TABLE_Y + L, 3 * L],  # 1: the top of the tallest (and leftmost) stack
            [-3 * L, TABLE_Y, 3 * L],  # 2: just right of the stack
            [0.0, TABLE_Y, 0.0],  # 3: the centre
            [4 * L, TABLE_Y, -4 * L],  # 4: the bottom right corner, the rightmost
        ]
    )
    careful = GRAMMARS[SyntheticGrammar.CAREFUL]
    probes = list(
        probes_of_world("train", "toy", 0, world, np.random.default_rng(0), True, careful)
    )
    blocks = {"leftmost": 1, "tallest-stack": 1, "right-of-leftmost": 2, "under-leftmost": 0}
    blocks |= {"centre": 3, "bottom-right-corner": 4, "rightmost": 4}
    offsets = {"left": [-1, 0, 0], "right": [1, 0, 0], "above": [0, 0, 1], "below": [0, 0, -1]}
    offsets |= {f"{name}-2": [2 * v for v in offset] for name, offset in offsets.items()}
    kinds = [p.kind.split("|") for p in probes]
    for (src, rel, ref), p in zip(kinds, probes, strict=True):
        if src in blocks:
            assert p.source == blocks[src], p.instruction
        target = np.asarray(p.target)
        if ref in blocks and rel != "on":  # beside a block, on the table, one or two spaces
            expected = world[blocks[ref]] + np.array(offsets[rel]) * L
            assert np.allclose(target, [expected[0], TABLE_Y, expected[2]], atol=1e-4)
        assert np.linalg.norm(target - world[p.source]) > 0.5 * L  # a move moves
        others = np.delete(world, p.source, axis=0)
        assert np.linalg.norm(others - target, axis=1).min() > 0.5 * L  # a free cell
        assert src != "under-leftmost"  # block 0 has a block on it: never moved
    assert {"tallest-stack", "bottom-right-corner", "right-of-leftmost"} <= {k[0] for k in kinds}
    assert "under-leftmost" in {k[2] for k in kinds}
    assert set(offsets) <= {k[1] for k in kinds}
    on_stack = [
        p.instruction
        for p, k in zip(probes, kinds, strict=True)
        if k[1:] == ["on", "tallest-stack"]
    ]
    assert on_stack and all(text.endswith("on top of the tallest stack") for text in on_stack)
    # The base and extended grammars still describe only blocks on the table.
    extended = GRAMMARS[SyntheticGrammar.EXTENDED]
    found = probes_of_world("train", "toy", 0, world, np.random.default_rng(0), True, extended)
    assert all(p.source != 1 for p in found)


def test_a_core_share_keeps_the_extended_kinds_common_in_the_careful_grammar() -> None:
    from blockmover.config import SyntheticGrammar
    from blockmover.grammar import GRAMMARS, _is_core

    rng = np.random.default_rng(4)
    worlds = [
        ("s", i, np.c_[rng.uniform(-5, 5, 8) * L, np.full(8, TABLE_Y), rng.uniform(-5, 5, 8) * L])
        for i in range(6)
    ]
    careful = GRAMMARS[SyntheticGrammar.CAREFUL]
    for core, low, high in ((0.5, 5, 5), (1.0, 10, 10)):
        probes = build_probes({"train": worlds}, 10, 0, False, careful, core)
        for i in range(len(worlds)):
            mine = [p for p in probes if p.start == i]
            assert len(mine) == 10
            assert low <= sum(_is_core(p.kind) for p in mine) <= high
    drawn = build_probes({"train": worlds}, 10, 0, False, careful)  # 0: alike from all kinds
    assert sum(_is_core(p.kind) for p in drawn) < 0.4 * len(drawn)


def _phrasings(grammar) -> set[str]:
    tables = (grammar.descriptors, grammar.relations, grammar.neighbours)
    found = {phrase for table in tables for phrases, _ in table.values() for phrase in phrases}
    return (
        found
        | {p for phrases in grammar.references.values() for p in phrases}
        | set(grammar.templates)
    )


def test_the_varied_grammar_adds_words_the_paraphrased_grammars_never_use() -> None:
    """`varied` holds every careful phrasing and more, none of them (nor any of their words
    the careful grammar lacks) the paraphrased grammars': those stay phrasings never trained
    on."""
    import re

    from blockmover.grammar import CAREFUL, CAREFUL_PARAPHRASED, PARAPHRASED, VARIED

    def words(phrases: set[str]) -> set[str]:
        return {w for p in phrases for w in re.findall(r"[a-z0-9]+", p)}

    careful, varied = _phrasings(CAREFUL), _phrasings(VARIED)
    paraphrased = _phrasings(PARAPHRASED) | _phrasings(CAREFUL_PARAPHRASED)
    added = varied - careful
    assert careful <= varied and len(added) > len(careful)
    assert not added & paraphrased
    assert not words(added) & (words(paraphrased) - words(careful))
    for table in (VARIED.descriptors, VARIED.relations, VARIED.neighbours):
        for phrases, _ in table.values():
            assert len(set(phrases)) == len(phrases)  # each phrasing drawn as often as another
    # "right" only ever names a side, so the mirror augmentation may swap it.
    assert not any(re.search(r"\bright (above|below|under|beneath|on top)\b", p) for p in added)


def test_the_varied_grammar_asks_the_careful_questions_in_more_words() -> None:
    """Same kinds, blocks and targets as the careful grammar, and in canonical phrasing the
    very same sentences; drawn, its sentences use the added phrasings."""
    from blockmover.config import SyntheticGrammar
    from blockmover.grammar import GRAMMARS

    careful, varied = GRAMMARS[SyntheticGrammar.CAREFUL], GRAMMARS[SyntheticGrammar.VARIED]
    assert varied.descriptors.keys() == careful.descriptors.keys()
    assert varied.relations.keys() == careful.relations.keys()
    assert varied.neighbours.keys() == careful.neighbours.keys()
    rng = np.random.default_rng(3)
    world = np.c_[rng.uniform(-5, 5, 10) * L, np.full(10, TABLE_Y), rng.uniform(-5, 5, 10) * L]
    world[9] = world[8] + [0.0, L, 0.0]  # a stack of two

    def asked(grammar, canonical: bool) -> list:
        found = probes_of_world(
            "train", "t", 0, world, np.random.default_rng(0), canonical, grammar
        )
        return [(p.kind, p.source, p.target, p.instruction) for p in found]

    assert asked(varied, True) == asked(careful, True)
    drawn_careful, drawn_varied = asked(careful, False), asked(varied, False)
    assert [row[:3] for row in drawn_varied] == [row[:3] for row in drawn_careful]
    careful_texts = {row[3] for row in drawn_careful}
    new = [row[3] for row in drawn_varied if row[3] not in careful_texts]
    assert len(new) > 0.5 * len(drawn_varied)


def test_the_counted_grammar_places_by_counted_and_diagonal_offsets_on_the_board() -> None:
    """Its blocks are the careful grammar's; its targets lie three or four spaces from the
    reference along one axis, or one space along both, on the table and on the board; none of
    its relation phrasings is a paraphrased grammar's (those stay unseen)."""
    from blockmover import probes as P
    from blockmover.config import SyntheticGrammar
    from blockmover.grammar import GRAMMARS, ON_BOARD

    careful, counted = GRAMMARS[SyntheticGrammar.CAREFUL], GRAMMARS[SyntheticGrammar.COUNTED]
    assert counted.descriptors.keys() == careful.descriptors.keys() and counted.on_board
    assert not counted.relations.keys() & careful.relations.keys()
    for _, offset in counted.relations.values():
        steps = sorted(np.abs(offset).tolist())
        assert offset[1] == 0 and steps in ([0.0, 0.0, 3.0], [0.0, 0.0, 4.0], [0.0, 1.0, 1.0])
    paraphrased = {
        phrase
        for grammar in (P.PARAPHRASED, P.CAREFUL_PARAPHRASED)
        for phrases, _ in grammar.relations.values()
        for phrase in phrases
    }
    assert not paraphrased & {ph for phrases, _ in counted.relations.values() for ph in phrases}
    rng = np.random.default_rng(5)
    world = np.c_[rng.uniform(-5, 5, 10) * L, np.full(10, TABLE_Y), rng.uniform(-5, 5, 10) * L]
    found = list(probes_of_world("train", "t", 0, world, np.random.default_rng(0), True, counted))
    assert found
    for probe in found:
        _, relation, _ = probe.kind.split("|")
        target = np.asarray(probe.target)
        assert np.all(np.abs(target[[0, 2]]) <= ON_BOARD) and np.isclose(target[1], TABLE_Y)
        offset = counted.relations[relation][1]
        gaps = np.linalg.norm((world + offset * L - target)[:, [0, 2]], axis=1)  # (N,)
        assert gaps.min() < 1e-3  # some block is the reference at that offset


def test_counted_sentences_are_added_only_when_asked() -> None:
    """`train.synthetic_counted` is 8 in `best` (v14, research/best-v14-rule.md) and 0 in every
    other shipped config, so those train as before."""
    from blockmover.config import load_config, shipped_configs

    counted = {name: load_config(name).train.synthetic_counted for name in shipped_configs()}
    assert counted.pop("best") == 8
    assert counted and all(n == 0 for n in counted.values())


def test_word_dropout_reads_words_as_unknown_and_never_padding() -> None:
    from blockmover.augment import drop_words

    words = torch.tensor([[5, 6, 7, 8, PAD, PAD], [9, 5, PAD, PAD, PAD, PAD]] * 200)  # (400, 6)
    batch = Batch(words, (words != PAD).sum(1), torch.zeros(400, 2, 3), torch.ones(400, 2, dtype=torch.bool), torch.zeros(400, dtype=torch.long), torch.zeros(400, 3))  # fmt: skip
    dropped = drop_words(batch, 0.25, torch.Generator().manual_seed(0))
    changed = dropped.words != words
    assert torch.all(dropped.words[changed] == UNK)
    assert torch.all(dropped.words[words == PAD] == PAD)
    assert 0.2 < changed.sum().item() / (words != PAD).sum().item() < 0.3
    kept = drop_words(batch, 0.0, torch.Generator().manual_seed(0))
    assert torch.equal(kept.words, words)


def test_a_training_epoch_drops_words_only_when_asked() -> None:
    """`train.word_dropout` reaches the training step; at 0 (every shipped config) the step
    draws nothing more, so its losses are the same as before the key existed."""
    from toys import tiny_config, toy_batch, toy_epoch

    def epoch(extra: list[str]) -> dict:
        torch.manual_seed(0)
        vocab, batch = toy_batch(8)
        return toy_epoch(tiny_config("full", ["train.batch_size=4", *extra]), vocab, batch)

    base = epoch([])
    assert epoch(["train.word_dropout=0.0"]) == base
    assert epoch(["train.word_dropout=0.5"]) != base
