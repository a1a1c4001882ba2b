"""The one world check (blockmover.worlds) and world files: every bad world a clear WorldError
naming the block and coordinate; Hypothesis properties of the check and of every source-target
model on any valid world (finite probabilities summing to 1, a finite target, permuting the
blocks permutes source_probs)."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from toys import SENTENCES, tiny_config

from blockmover import api
from blockmover.api import BlockMover
from blockmover.config import shipped_configs
from blockmover.constants import MAX_BLOCKS, TABLE_Y, WORLD_LIMITS
from blockmover.data import Vocab
from blockmover.model import build_model
from blockmover.predict import TrainedModel
from blockmover.worlds import WorldError, check_world, read_world

B = [0.0, TABLE_Y, 0.0]  # one good block

# (name, world, fragments the message must hold)
BAD_WORLDS = [
    ("empty", [], ["world is empty", f"1 to {MAX_BLOCKS}"]),
    ("21 blocks", [B] * 21, ["21 blocks", f"at most {MAX_BLOCKS}"]),
    ("1000 blocks", [B] * 1000, ["1000 blocks"]),
    ("a string", "blocks", ["list of blocks", "str"]),
    ("a dict", {"world": [B]}, ["list of blocks", "dict"]),
    ("None", None, ["list of blocks", "NoneType"]),
    ("a number", 5, ["list of blocks", "int"]),
    ("a flat block", B, ["block 0", "3 numbers"]),
    ("block a number", [B, 5], ["block 1", "3 numbers"]),
    ("block a string", ["0 0 0"], ["block 0", "3 numbers"]),
    ("block a dict", [{"x": 0, "y": 0, "z": 0}], ["block 0", "3 numbers"]),
    ("block empty", [[]], ["block 0", "got 0"]),
    ("two coordinates", [B, [0, 0.1]], ["block 1", "3 numbers", "got 2"]),
    ("four coordinates", [[0, 0.1, 0, 1]], ["block 0", "got 4"]),
    ("booleans", [[True, False, True]], ["block 0, x", "boolean"]),
    ("one boolean", [[0, 0.1, True]], ["block 0, z", "boolean"]),
    ("numeric strings", [["0.1", "0.0762", "0"]], ["block 0, x", "string", "without quotes"]),
    ("word string", [B, B, [0, "up", 0]], ["block 2, y", "string"]),
    ("empty string", [["", 0.1, 0]], ["block 0, x", "string"]),
    ("null", [[None, 0.1, 0]], ["block 0, x", "null"]),
    ("nested list", [[[0], 0.1, 0]], ["block 0, x", "list"]),
    ("dict coordinate", [[0, {"v": 1}, 0]], ["block 0, y", "dict"]),
    ("bytes", [[b"1", 0.1, 0]], ["block 0, x", "bytes"]),
    ("complex", [[1j, 0.1, 0]], ["block 0, x", "complex"]),
    ("nan x", [[math.nan, 0.1, 0]], ["block 0, x", "finite"]),
    ("inf y", [[0, math.inf, 0]], ["block 0, y", "finite"]),
    ("-inf z", [[0, 0.1, -math.inf]], ["block 0, z", "finite"]),
    ("huge int", [[10**400, 0.1, 0]], ["block 0, x", "finite"]),
    ("1e30 x", [[1e30, 0.1, 0]], ["block 0, x = 1e+30", "at most 3 m"]),
    ("-1e30 z", [[0, 0.1, -1e30]], ["block 0, z = -1e+30", "at most 3 m"]),
    ("1e30 y", [[0, 1e30, 0]], ["block 0, y = 1e+30", "0 to 3 m"]),
    ("x just off", [[3.0001, 0.1, 0]], ["block 0, x = 3.0001", "off the board"]),
    ("z off", [[0, 0.1, -3.5]], ["block 0, z = -3.5", "off the board"]),
    ("y below table", [[0, -0.0001, 0]], ["block 0, y = -0.0001", "0 to 3 m"]),
    ("y too high", [[0, 3.01, 0]], ["block 0, y = 3.01"]),
    ("last of 20", [B] * 19 + [[0, 0.1, 9]], ["block 19, z = 9"]),
    ("numpy nan", np.array([[0.0, 0.1, np.nan]]), ["block 0, z", "finite"]),
    ("numpy bools", np.array([[True, False, True]]), ["block 0, x", "boolean"]),
    ("numpy 1-D", np.zeros(3), ["block 0", "3 numbers"]),
    ("tuples, bad", ((0.0, 0.1, 0.0), (0.0, "a", 0.0)), ["block 1, y", "string"]),
]


@pytest.mark.parametrize(
    ("world", "fragments"),
    [case[1:] for case in BAD_WORLDS],
    ids=[case[0] for case in BAD_WORLDS],
)
@pytest.mark.parametrize("check", [check_world, api.check_world], ids=["worlds", "api"])
def test_bad_world_is_a_clear_error(check, world, fragments) -> None:
    with pytest.raises(WorldError) as caught:
        check(world)
    message = str(caught.value)
    assert "\n" not in message and len(message) < 200, message
    for fragment in fragments:
        assert fragment in message, message


def test_a_world_error_is_a_value_error() -> None:
    """So the CLI's and the server's ValueError handling catch it."""
    assert issubclass(WorldError, ValueError)


def test_block_limit_is_a_parameter() -> None:
    with pytest.raises(WorldError, match="6 blocks; this model takes at most 5"):
        check_world([B] * 6, max_blocks=5)
    assert len(check_world([B] * 5, max_blocks=5)) == 5


GOOD_WORLDS = [
    ("one block", [B]),
    ("twenty blocks", [B] * MAX_BLOCKS),
    ("the limits", [[3, 0, -3], [-3, 3, 3], [-3.0, 3.0, 3.0]]),
    ("integers", [[0, 0, 0], [1, 3, -3]]),
    ("negative zero", [[-0.0, 0.0, -0.0]]),
    ("tuples", ((0.1, TABLE_Y, 0.2),)),
    ("numpy float32", np.array([[0.1, TABLE_Y, 0.2]], dtype=np.float32)),
    ("numpy scalars", [[np.float64(0.5), np.int64(0), np.float32(-0.5)]]),
]


@pytest.mark.parametrize("world", [c[1] for c in GOOD_WORLDS], ids=[c[0] for c in GOOD_WORLDS])
def test_good_worlds_pass_as_plain_floats(world) -> None:
    checked = check_world(world)
    assert all(type(v) is float for block in checked for v in block)
    assert np.array_equal(np.asarray(checked), np.asarray(world, dtype=np.float64))
    assert api.check_world(world).shape == (len(checked), 3)


# ---------------------------------------------------------------- world and scene files


def _scene(states) -> str:
    return json.dumps({"filename": "final_1", "states": states, "notes": []}) + "\n"


def _gz(data: bytes) -> bytes:
    return gzip.compress(data)


# (name, file name, content (bytes or str), read_world arguments, fragments)
BAD_FILES = [
    ("100k nested brackets", "w.json", "[" * 100_000 + "]" * 100_000, {}, ["nested too deeply"]),
    ("empty file", "w.json", "", {}, ["is empty"]),
    ("blank file", "w.json", " \n\t", {}, ["is empty"]),
    ("not JSON", "w.json", "0 0 0\n1 1 1", {}, ["not valid JSON", "list of blocks"]),
    ("truncated JSON", "w.json", "[[0, 0.1, 0], [0", {}, ["not valid JSON"]),
    ("an object", "w.json", '{"positions": []}', {}, ['without "blocks"', "list of blocks"]),
    ("empty blocks key", "w.json", '{"blocks": []}', {}, ["world is empty"]),
    (
        "labels miscount",
        "w.json",
        '{"blocks": [[0, 0.1, 0]], "labels": ["1", "2"]}',
        {},
        ["2 labels for 1 blocks"],
    ),
    (
        "empty label",
        "w.json",
        '{"blocks": [[0, 0.1, 0]], "labels": [" "]}',
        {},
        ["label 0 is empty"],
    ),
    (
        "long label",
        "w.json",
        '{"blocks": [[0, 0.1, 0]], "labels": ["' + "x" * 41 + '"]}',
        {},
        ["41 characters"],
    ),
    ("label not text", "w.json", '{"blocks": [[0, 0.1, 0]], "labels": [7]}', {}, ["label 0 is 7"]),
    ("empty world key", "w.json", '{"world": []}', {}, ["world is empty"]),
    ("booleans", "w.json", "[[true, false, true]]", {}, ["block 0, x", "boolean"]),
    ("strings", "w.json", '[["0.1", "0.0762", "0"]]', {}, ["block 0, x", "string"]),
    ("1e30", "w.json", "[[1e30, 0.0762, 0]]", {}, ["block 0, x = 1e+30", "at most 3 m"]),
    ("NaN literal", "w.json", "[[0, NaN, 0]]", {}, ["block 0, y", "finite"]),
    ("Infinity literal", "w.json", "[[0, 0.1, -Infinity]]", {}, ["block 0, z", "finite"]),
    ("1e999", "w.json", "[[1e999, 0.1, 0]]", {}, ["block 0, x", "finite"]),
    ("two coordinates", "w.json", "[[0, 0.1]]", {}, ["block 0", "got 2"]),
    ("not UTF-8", "w.json", b"[[0, 0.1, 0]] \xff\xfe", {}, ["not UTF-8"]),
    ("damaged gzip world", "w.json.gz", b"\x1f\x8b\x08\x00garbage", {}, ["damaged gzip"]),
    ("missing file", None, None, {"world": "nope.json"}, ["cannot read", "nope.json"]),
    ("a folder", None, None, {"world": "."}, ["cannot read"]),
    ("both options", "w.json", "[[0, 0.1, 0]]", {"scene": "w.json"}, ["exactly one"]),
    ("truncated scene gz", "s.json.gz", None, {}, ["damaged gzip", "s.json.gz"]),
    ("random bytes gz", "s.json.gz", bytes(range(256)) * 4, {}, ["damaged gzip"]),
    ("gz of binary", "s.json.gz", _gz(b"\xff\xfe\x00" * 50), {}, ["not UTF-8"]),
    ("scene not JSON", "s.json", "final_1 states", {}, ["not valid JSON", "scene"]),
    ("scene nested", "s.json", "[" * 100_000, {}, ["nested too deeply"]),
    ("scene empty", "s.json", "", {}, ["is empty"]),
    ("scene a list", "s.json", "[1, 2]\n", {}, ["not a scene file"]),
    ("no states", "s.json", '{"filename": "x"}\n', {}, ["not a scene file", "--world"]),
    ("states a dict", "s.json", '{"states": {"0": []}}\n', {}, ["not a scene file"]),
    ("no state at all", "s.json", _scene([]), {}, ["not a scene file"]),
    ("state out of range", "s.json", _scene([[B]]), {"state": 11}, ["states 0 to 0", "11"]),
    ("negative state", "s.json", _scene([[B], [B]]), {"state": -1}, ["states 0 to 1"]),
    (
        "bad block in state",
        "s.json",
        _scene([[B], [B, [0, 1]]]),
        {"state": 1},
        ["state 1: block 1"],
    ),
    ("state a number", "s.json", _scene([7]), {}, ["state 0", "list of blocks"]),
]


@pytest.mark.parametrize(
    ("name", "content", "kwargs", "fragments"),
    [c[1:] for c in BAD_FILES],
    ids=[c[0] for c in BAD_FILES],
)
def test_bad_world_file_is_a_clear_error(
    tmp_path: Path, monkeypatch, name, content, kwargs, fragments
) -> None:
    monkeypatch.chdir(tmp_path)
    if name is not None:
        path = tmp_path / name
        if content is None:  # a real scene file cut in half
            whole = _gz(_scene([[B] * 10] * 11).encode())
            content = whole[: len(whole) // 2]
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        kwargs = {("scene" if name.startswith("s.") else "world"): path, **kwargs}
    kwargs = {k: Path(v) if isinstance(v, str) else v for k, v in kwargs.items()}
    with pytest.raises(WorldError) as caught:
        read_world(**kwargs)
    message = str(caught.value)
    assert "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, message
    if name is not None and "exactly one" not in message:
        assert name in message  # names the file


def test_neither_world_nor_scene() -> None:
    with pytest.raises(WorldError, match="exactly one of --world FILE or --scene FILE"):
        read_world()


def test_good_world_and_scene_files(tmp_path: Path) -> None:
    (tmp_path / "w.json").write_text(json.dumps({"world": [B, [0.3, TABLE_Y, 0.3]]}))
    assert read_world(tmp_path / "w.json") == [B, [0.3, TABLE_Y, 0.3]]
    (tmp_path / "s.json.gz").write_bytes(_gz(_scene([[B], [B, B]]).encode()))
    assert read_world(scene=tmp_path / "s.json.gz", state=1) == [B, B]


# ---------------------------------------------------------------- properties of the check

x_or_z = st.floats(*WORLD_LIMITS["x"], allow_nan=False)
height = st.floats(*WORLD_LIMITS["y"], allow_nan=False)
blocks = st.tuples(x_or_z, height, x_or_z).map(list)
worlds = st.lists(blocks, min_size=1, max_size=MAX_BLOCKS)


@given(worlds)
def test_any_valid_world_passes_unchanged(world) -> None:
    assert check_world(world) == world


bad_values = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, True, False, None, "0.1", [0.1]]),
    st.floats(min_value=3.0, exclude_min=True, allow_infinity=False),
    st.floats(max_value=-3.0, exclude_max=True, allow_infinity=False),
)


@given(worlds, st.data())
def test_any_bad_coordinate_is_named(world, data) -> None:
    i = data.draw(st.integers(0, len(world) - 1))
    axis = data.draw(st.integers(0, 2))
    value = data.draw(bad_values)
    world[i][axis] = value
    with pytest.raises(WorldError) as caught:
        check_world(world)
    assert f"block {i}, {'xyz'[axis]}" in str(caught.value)


# ---------------------------------------------------------------- properties of the models


def _kind(name: str) -> str:
    kind = tiny_config(name).model.kind
    return str(getattr(kind, "value", kind))


SOURCE_TARGET = sorted(name for name in shipped_configs() if not _kind(name).startswith("bisk"))
WORDS = sorted({w for s in SENTENCES for w in s.split()} | {"zorblax", "stack", "onto"})
instructions = st.lists(st.sampled_from(WORDS), min_size=1, max_size=12).map(" ".join)
_MOVERS: dict[str, BlockMover] = {}


def _mover(name: str) -> BlockMover:
    """A tiny untrained model of config `name` (eval mode: no dropout), built once."""
    if name not in _MOVERS:
        cfg = tiny_config(name)
        vocab = Vocab.build(SENTENCES)
        model = build_model(cfg.model, len(vocab)).eval()
        _MOVERS[name] = BlockMover([TrainedModel(None, cfg, vocab, model, 0)])  # type: ignore[arg-type]
    return _MOVERS[name]


def test_the_property_tests_cover_the_paper_variants() -> None:
    assert {"full", "dual", "last-hidden", "sampling"} <= set(SOURCE_TARGET)
    assert not {"bisk-ffn", "bisk-rnn"} & set(SOURCE_TARGET)


@pytest.mark.parametrize("name", SOURCE_TARGET)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(world=worlds, instruction=instructions, data=st.data())
def test_any_valid_world_gives_finite_answers_and_permutes(name, world, instruction, data) -> None:
    mover = _mover(name)
    result = mover.predict(world, instruction)
    n = len(world)
    for probs in (result.source_probs, result.reference_probs):
        assert len(probs) == n and all(math.isfinite(p) and p >= 0 for p in probs)
        assert sum(probs) == pytest.approx(1.0, abs=1e-4)
    assert len(result.target) == 3 and all(math.isfinite(v) for v in result.target)
    assert all(math.isfinite(v) for v in result.offset)

    order = data.draw(st.permutations(range(n)))
    permuted = mover.predict([world[i] for i in order], instruction)
    expected = [result.source_probs[i] for i in order]
    assert permuted.source_probs == pytest.approx(expected, abs=1e-5)
