"""The Python API on a hand-made world, with an untrained tiny model (no data needed)."""

from __future__ import annotations

import json

import pytest
import torch
from toys import SENTENCES, imports_torch_dynamo, tiny_config

from blockmover.api import BlockMover, DictPredictor, check_world
from blockmover.data import Vocab
from blockmover.model import build_model
from blockmover.predict import TrainedModel

WORLD = [[-0.3, 0.0762, 0.4], [0.25, 0.0762, 0.4], [0.25, 0.2286, 0.4], [0.0, 0.0762, -0.5]]


def _mover(name: str = "full", extra: list[str] | None = None) -> BlockMover:
    cfg = tiny_config(name, extra)
    vocab = Vocab.build(SENTENCES)
    model = build_model(cfg.model, len(vocab)).eval()
    return BlockMover([TrainedModel(None, cfg, vocab, model, 0)])  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("name", "readout"),
    [
        ("full", "auto"),
        ("dual", "auto"),
        ("sampling", "most-probable"),
        ("sampling", "expectation"),
    ],
)
def test_predict_on_a_hand_made_world(name, readout):
    """The target is read out as the run's `loss.readout` says, and `target_mode` names it."""
    mover = _mover(name, [f"loss.readout={readout}"])
    result = mover.predict(WORLD, "move the left block onto the zorblax stack")
    by_reference = readout == "most-probable"
    assert 0 <= result.source < 4 and 0 <= result.reference < 4
    assert len(result.source_probs) == len(result.reference_probs) == 4
    assert sum(result.source_probs) == pytest.approx(1, abs=1e-4)
    assert result.source == max(range(4), key=lambda i: result.source_probs[i])
    assert result.unknown_words == ["onto", "zorblax"]
    assert len(result.target) == len(result.offset) == 3
    if by_reference:  # one interpretable reference block plus the offset
        expected = [WORLD[result.reference][k] + result.offset[k] for k in range(3)]
        assert result.target == pytest.approx(expected, abs=1e-5)
    else:  # E[R] + mu_o
        expected = [
            sum(p * b[k] for p, b in zip(result.reference_probs, WORLD, strict=True))
            + result.offset[k]
            for k in range(3)
        ]
        assert result.target == pytest.approx(expected, abs=1e-4)
    assert (result.source_word_weights is not None) == (name == "dual")
    if name == "dual":
        assert len(result.source_word_weights) == len(result.words)
    assert type(result.target_mode) is str
    assert result.target_mode == ("sampling" if by_reference else "expectation")
    json.dumps(result.to_dict())  # JSON-ready


def test_batched_equals_one_at_a_time():
    mover = _mover()
    worlds = [WORLD, WORLD[:2], WORLD + [[0.5, 0.0762, 0.5]]]
    texts = [
        "move the left block",
        "put the top block on the stack",
        "the rightmost block goes left",
    ]
    batched = mover.predict_many(worlds, texts)
    for world, text, result in zip(worlds, texts, batched, strict=True):
        single = mover.predict(world, text)
        assert single.source == result.source
        assert single.target == pytest.approx(result.target, abs=1e-5)


@pytest.mark.parametrize(
    "world",
    [[], [[0, 0]], [[0, 0, float("nan")]], [[0, 0, 0]] * 21, "blocks", [[0, 0, "x"]]],
)
def test_bad_worlds_get_a_clear_error(world):
    with pytest.raises(ValueError, match="block|world|finite"):
        check_world(world)


def test_empty_instruction_is_an_error():
    with pytest.raises(ValueError, match="instruction"):
        _mover().predict(WORLD, "   ")


def test_server_predictor_answers_plain_dicts():
    predictor = DictPredictor(_mover())
    answer = predictor.predict(WORLD, "move the left block")
    assert {"source", "source_probs", "reference", "reference_probs", "offset", "target"} <= set(
        answer
    )
    assert predictor.max_blocks == 20
    torch.testing.assert_close(
        torch.tensor(sum(answer["reference_probs"])), torch.tensor(1.0), atol=1e-4, rtol=0
    )


def test_server_with_the_real_model():
    from fastapi.testclient import TestClient

    from blockmover.serve import create_app

    client = TestClient(
        create_app(DictPredictor(_mover()), {"dev": []}), base_url="http://localhost"
    )
    good = client.post("/api/predict", json={"world": WORLD, "instruction": "move the left block"})
    assert good.status_code == 200 and len(good.json()["target"]) == 3
    for bad in (
        {"world": WORLD},
        {"world": [[0, 0]], "instruction": "x"},
        {"world": WORLD, "instruction": "x" * 1001},
        {"world": [[0, 0, 1e9]], "instruction": "x"},
    ):
        response = client.post("/api/predict", json=bad)
        assert 400 <= response.status_code < 500 and "error" in response.json()


def test_loading_and_predicting_do_not_import_torch_dynamo() -> None:
    """`blockmover.load()` builds a shape skeleton on the meta device; nn.Embedding's `normal_`
    there would import torch._dynamo unless `predict._ShapesOnly` skips it."""
    code = (
        "import blockmover\n"
        "model = blockmover.load()\n"
        "model.predict([[0.0, 0.0762, 0.0], [0.3, 0.0762, 0.0]], 'move the left block')\n"
    )
    assert not imports_torch_dynamo(code)


def test_labeled_worlds_go_to_the_labeled_members_loaded_once():
    """A mover with a `labeled` loader answers worlds with labels by those members (loaded on
    the first such world, once) and blank worlds by its own, each in its place in a batch."""
    blank, labeled = _mover(), _mover("best", ["model.block_labels=true"])
    calls = []

    def load_labeled():
        calls.append(1)
        return labeled.members

    mover = BlockMover(blank.members, labeled=load_labeled)
    mover.predict(WORLD, "move the left block onto the right one")
    assert calls == []  # a blank world loads nothing more
    names = ["1", "2", "3", "4"]
    texts = ["move 1 onto 2", "move the left block right", "put 3 left of 4"]
    mixed = mover.predict_many([WORLD] * 3, texts, [names, None, names])
    assert calls == [1]
    alone = [
        labeled.predict(WORLD, texts[0], names),
        blank.predict(WORLD, texts[1]),
        labeled.predict(WORLD, texts[2], names),
    ]
    for got, want in zip(mixed, alone, strict=True):  # a batch pads: rounding may differ
        assert got.source == want.source and got.labels == want.labels
        assert got.placed_target == pytest.approx(want.placed_target, abs=1e-5)
    mover.predict(WORLD, texts[0], names)
    assert calls == [1] and mover.for_labeled_worlds() is mover.for_labeled_worlds()
    assert blank.for_labeled_worlds() is blank  # no loader: the mover reads labels itself


def test_a_run_folder_answers_labeled_worlds_itself(tmp_path, monkeypatch):
    """`blockmover.load(RUN)` reads every world with RUN; only `load()` with no run folder
    takes the shipped labeled weights for labeled worlds."""
    import blockmover.api as api

    monkeypatch.setattr(
        api,
        "load_runs",
        lambda dirs, device="cpu", dataset="blank", mirror_average=None: _mover().members,
    )
    monkeypatch.setattr(api, "shipped", lambda device="cpu", mirror_average=None: lambda: [])
    assert api.load(tmp_path)._load_labeled is None
    assert api.load()._load_labeled is not None
