"""The read-out chosen when predicting (`--readout`, `load(..., readout=)`, the request's
`readout`) and the placed target beside the raw one, in every way a prediction comes out: the
Python API, `predict`, `evaluate` and the server."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from toys import SENTENCES, tiny_config
from typer.testing import CliRunner

import blockmover
from blockmover.api import BlockMover, DictPredictor
from blockmover.cli import app
from blockmover.constants import BLOCK_LENGTH as S
from blockmover.constants import LABELED_GRID, TABLE_Y
from blockmover.data import Vocab
from blockmover.errors import InputError
from blockmover.model import build_model
from blockmover.model.output import on_grid
from blockmover.predict import TrainedModel
from blockmover.serve import create_app

runner = CliRunner()

# The world: "move the left block onto the right one".
WORLD = [[-0.3, 0.0762, 0.4], [0.25, 0.0762, 0.4], [0.0, 0.0762, -0.5]]
ONTO = "move the left block onto the right one"


VOCAB = Vocab.build(SENTENCES)
MODEL = build_model(tiny_config("full").model, len(VOCAB)).eval()  # untrained, shared


def _tiny(own: str = "auto", readout: str | None = None) -> BlockMover:
    """The tiny model as a run that reads its target by `own`, asked to read by `readout`."""
    cfg = tiny_config("full", [f"loss.readout={own}"])
    member = TrainedModel(None, cfg, VOCAB, MODEL, 0)  # type: ignore[arg-type]
    return BlockMover([member], readout=readout)


@pytest.mark.parametrize("readout", ["expectation", "most-probable"])
def test_a_readout_asked_for_equals_the_run_trained_to_read_that_way(readout) -> None:
    own = _tiny(readout).predict(WORLD, "move the left block")
    asked = _tiny("auto", readout=readout).predict(WORLD, "move the left block")
    per_call = _tiny("auto").predict(WORLD, "move the left block", readout=readout)
    for result in (asked, per_call):
        assert result.target == own.target
        assert result.placed_target == own.placed_target
        assert result.readout == readout
        assert result.target_mode == ("sampling" if readout == "most-probable" else "expectation")


def test_the_default_is_the_runs_own_readout() -> None:
    result = _tiny("most-probable").predict(WORLD, "move the left block")
    assert result.readout == "most-probable" and result.target_mode == "sampling"
    expected = [WORLD[result.reference][k] + result.offset[k] for k in range(3)]
    assert result.target == pytest.approx(expected, abs=1e-5)


def test_an_unknown_readout_is_refused_naming_the_choices() -> None:
    with pytest.raises(InputError, match="expectation, most-probable"):
        blockmover.load(readout="sampling")
    with pytest.raises(InputError, match="most-probable"):
        _tiny().predict(WORLD, "move it", readout="mode")


def test_most_probable_and_placement_put_the_block_on_the_right_block() -> None:
    # The example, with the shipped weights: by expectation the raw target hangs in
    # front of the right block at a height no block rests at; by the most probable reference
    # and placed, the block sits on the right block.
    raw = blockmover.load().predict(WORLD, ONTO)
    assert raw.source == 0 and raw.reference == 1
    assert raw.readout == "expectation"
    placed = blockmover.load(readout="most-probable").predict(WORLD, ONTO)
    x, y, z = placed.placed_target
    right = WORLD[1]
    assert y == pytest.approx(TABLE_Y + S, abs=1e-6)  # one level up: on a block
    assert abs(x - right[0]) <= S / 2 and abs(z - right[2]) <= S / 2  # over the right one
    assert placed.target != placed.placed_target  # the raw target is kept as it was


def test_cli_predict_world_carries_both_targets(tmp_path) -> None:
    path = tmp_path / "world.json"
    path.write_text(json.dumps(WORLD))
    result = runner.invoke(
        app, ["predict", "--world", str(path), "--instruction", ONTO, "--readout", "most-probable"]
    )
    assert result.exit_code == 0, result.output
    answer = json.loads(result.stdout.splitlines()[-1])
    assert answer["readout"] == "most-probable"
    assert answer["placed_target"][1] == pytest.approx(TABLE_Y + S, abs=1e-6)
    assert len(answer["target"]) == 3


def test_cli_refuses_an_unknown_readout_in_one_line(tmp_path) -> None:
    for command in ("predict", "evaluate", "serve"):
        result = runner.invoke(app, [command, "--readout", "mean", "--split", "dev"][:3])
        assert result.exit_code == 2, (command, result.output)
        assert "error:" in result.output and "most-probable" in result.output


def test_evaluate_keeps_the_five_and_adds_the_placed_target(data_dir, tmp_path) -> None:
    lines = {}
    for readout in (None, "most-probable"):
        args = ["evaluate", "--split", "dev", "--data-dir", str(data_dir)]
        errors = tmp_path / f"{readout}.jsonl"
        args += ["--errors", str(errors)] + (["--readout", readout] if readout else [])
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        lines[readout] = json.loads(result.stdout.strip().splitlines()[-1])
        rows = [json.loads(line) for line in errors.read_text().splitlines()]
        for row in rows:
            assert len(row["target"]) == len(row["placed_target"]) == 3
        placed = np.array([r["placed_target_error"] for r in rows])
        assert lines[readout]["placed_target_mean"] == pytest.approx(placed.mean())
        assert lines[readout]["placed_target_median"] == pytest.approx(np.median(placed))
        assert lines[readout]["placed_target_occupiable"] == 1.0
    own, most = lines[None], lines["most-probable"]
    five = ("source_acc", "source_mean", "source_median", "target_mean", "target_median")
    assert all(key in own and key in most for key in five)
    assert own["readout"] is None and most["readout"] == "most-probable"
    assert most["target_mean"] != own["target_mean"]  # the shipped run reads E[R]
    assert most["source_acc"] == own["source_acc"]  # the read-out is the target's only


def test_server_passes_the_readout_and_answers_the_placed_target(fake_predictor) -> None:
    predictor = fake_predictor()
    client = TestClient(create_app(predictor), base_url="http://localhost")
    for readout in (None, "most-probable", "expectation"):
        body = {"world": WORLD, "instruction": "move it"}
        body |= {"readout": readout} if readout else {}
        answer = client.post("/api/predict", json=body)
        assert answer.status_code == 200
        assert len(answer.json()["placed_target"]) == 3
    assert predictor.readouts == [None, "most-probable", "expectation"]
    bad = client.post("/api/predict", json={"world": WORLD, "instruction": "x", "readout": "mode"})
    assert bad.status_code == 422 and "readout" in bad.json()["error"]
    health = client.get("/api/health").json()
    assert health["readouts"] == ["expectation", "most-probable", "grid"]


def test_server_with_a_model_reads_the_target_as_asked() -> None:
    predictor = DictPredictor(_tiny("auto"))
    assert predictor.readout == "expectation"
    client = TestClient(create_app(predictor), base_url="http://localhost")
    body = {"world": WORLD, "instruction": "move the left block", "readout": "most-probable"}
    answer = client.post("/api/predict", json=body).json()
    assert answer["readout"] == "most-probable"
    expected = [WORLD[answer["reference"]][k] + answer["offset"][k] for k in range(3)]
    assert answer["target"] == pytest.approx(expected, abs=1e-5)
    assert answer["placed_target"][1] in (pytest.approx(TABLE_Y), pytest.approx(TABLE_Y + S))


def test_grid_readout_is_the_expectation_on_the_labeled_lattice() -> None:
    predictor = DictPredictor(_tiny("auto"))
    client = TestClient(create_app(predictor), base_url="http://localhost")
    body = {"world": WORLD, "instruction": "move the left block"}
    mean = client.post("/api/predict", json=body | {"readout": "expectation"}).json()
    grid = client.post("/api/predict", json=body | {"readout": "grid"}).json()
    assert grid["readout"] == "grid" and grid["target_mode"] == "expectation"
    assert grid["source"] == mean["source"] and grid["offset"] == mean["offset"]
    for axis in (0, 2):  # x and z: the lattice point nearest t_E
        steps = grid["target"][axis] / LABELED_GRID
        assert steps == pytest.approx(round(steps), abs=1e-4)
        assert abs(grid["target"][axis] - mean["target"][axis]) <= LABELED_GRID / 2 + 1e-6
        assert steps == pytest.approx(round(mean["target"][axis] / LABELED_GRID), abs=1e-4)
    assert grid["target"][1] == pytest.approx(mean["target"][1], abs=1e-6)  # y stays t_E's


def test_an_ensemble_read_by_grid_snaps_its_members_combined_expectation(monkeypatch) -> None:
    """Two members that read `grid`, whose t_E lie 0.3 and 0.9 lattice steps along x: the
    ensemble's target is the lattice point nearest the mean of their t_E (1 step), on the
    lattice as each member's is, not the mean of their snapped targets (0.5 steps)."""
    import torch

    from blockmover import predict as P
    from blockmover.config import TargetReadout

    step = LABELED_GRID / S  # block lengths
    real = P.run_model

    def placed_at(member, batch, readout=None):  # noqa: ANN001, ANN202
        out = real(member, batch, readout)
        t_e = torch.zeros_like(out["target"])  # (B, 3)
        t_e[:, 0], t_e[:, 1] = steps_of[id(member)] * step, 0.25  # this member's t_E
        asked = P.member_readout(member, readout)
        out["target"] = on_grid(t_e) if asked == TargetReadout.GRID else t_e
        return out

    monkeypatch.setattr(P, "run_model", placed_at)
    cfg = tiny_config("full", ["loss.readout=grid"])
    members = [TrainedModel(None, cfg, VOCAB, MODEL, 0) for _ in range(2)]  # type: ignore[arg-type]
    steps_of = {id(members[0]): 0.3, id(members[1]): 0.9}  # lattice steps along x
    one = BlockMover(members).predict(WORLD, ONTO)
    assert one.readout == "grid"
    assert one.target[0] == pytest.approx(LABELED_GRID, abs=1e-6)  # round(0.6) steps, not 0.5
    assert one.target[1] == pytest.approx(0.25 * S, abs=1e-6)  # y stays the mean t_E's
    read_by_mean = BlockMover(members, readout="expectation").predict(WORLD, ONTO)
    assert read_by_mean.target[0] == pytest.approx(0.6 * LABELED_GRID, abs=1e-6)
    for member, snapped in zip(members, (0.0, LABELED_GRID), strict=True):
        assert BlockMover([member]).predict(WORLD, ONTO).target[0] == pytest.approx(
            snapped, abs=1e-6
        )
