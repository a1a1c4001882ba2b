"""Bad input on the command line (`predict` with --world / --scene / --instruction, `serve`'s
options): each case is one line `error: ...` naming the problem, exit status 2. The run folder
is a tiny untrained model; no data and no training needed."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from test_serve_live import write_untrained_run
from typer.testing import CliRunner

from blockmover.api import BlockMover, DictPredictor
from blockmover.cli import app
from blockmover.constants import TABLE_Y
from blockmover.evaluate import load_runs
from blockmover.serve import create_app
from blockmover.worlds import WorldError, check_world

runner = CliRunner()
B = [0.0, TABLE_Y, 0.0]
GOOD = json.dumps([B, [0.3, TABLE_Y, 0.3], [-0.4, TABLE_Y, 0.2]])


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    return write_untrained_run(tmp_path_factory.mktemp("cli") / "run")


def _scene(states) -> str:
    return json.dumps({"filename": "final_1", "states": states, "notes": []}) + "\n"


def assert_user_error(result, *fragments: str) -> str:
    """Exit 2 and one line 'error: ...' holding every fragment; no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def _truncated_scene() -> bytes:
    whole = gzip.compress(_scene([[B] * 10] * 11).encode())
    return whole[: len(whole) // 2]


# (name, file name, content, extra arguments, fragments); the file goes to --world or --scene
BAD_WORLD_INPUTS = [
    ("100k nested brackets", "w.json", "[" * 100_000 + "]" * 100_000, [], ["nested too deeply"]),
    ("booleans", "w.json", "[[true, false, true]]", [], ["block 0, x", "boolean"]),
    ("numeric strings", "w.json", '[["0.1", "0.0762", "0"]]', [], ["block 0, x", "string"]),
    ("1e30", "w.json", "[[1e30, 0.0762, 0]]", [], ["x = 1e+30", "at most 3 m"]),
    ("NaN", "w.json", "[[NaN, 0.0762, 0]]", [], ["block 0, x", "finite"]),
    ("-Infinity", "w.json", "[[0, 0.0762, -Infinity]]", [], ["block 0, z", "finite"]),
    ("empty world", "w.json", "[]", [], ["world is empty"]),
    ("21 blocks", "w.json", json.dumps([B] * 21), [], ["21 blocks", "at most 20"]),
    ("empty file", "w.json", "", [], ["is empty"]),
    ("not JSON", "w.json", "0 0.0762 0", [], ["not valid JSON"]),
    ("not UTF-8", "w.json", b"\xff\xfe[[0, 0.1, 0]]", [], ["not UTF-8"]),
    ("two coordinates", "w.json", "[[0, 0.0762]]", [], ["block 0", "got 2"]),
    ("below the table", "w.json", "[[0, -0.5, 0]]", [], ["block 0, y = -0.5", "0 to 3 m"]),
    ("off the board", "w.json", json.dumps([B, [0, 0.1, 7]]), [], ["block 1, z = 7"]),
    ("an object", "w.json", '{"positions": []}', [], ['without "blocks"', "list of blocks"]),
    ("truncated scene", "s.json.gz", _truncated_scene(), [], ["s.json.gz", "damaged gzip"]),
    ("random bytes scene", "s.json.gz", bytes(range(256)), [], ["s.json.gz", "damaged gzip"]),
    ("scene without states", "s.json", '{"filename": "x"}\n', [], ["not a scene file"]),
    ("scene not JSON", "s.json", "states: []\n", [], ["s.json", "not valid JSON"]),
    ("state out of range", "s.json", _scene([[B], [B]]), ["--state", "99"], ["states 0 to 1"]),
    (
        "bad block in state",
        "s.json",
        _scene([[B], [B, [1]]]),
        ["--state", "1"],
        ["state 1: block 1"],
    ),
]


@pytest.mark.parametrize(
    ("name", "content", "extra", "fragments"),
    [c[1:] for c in BAD_WORLD_INPUTS],
    ids=[c[0] for c in BAD_WORLD_INPUTS],
)
def test_predict_bad_world(run, tmp_path, name, content, extra, fragments) -> None:
    path = tmp_path / name
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    option = "--scene" if name.startswith("s.") else "--world"
    args = ["predict", str(run), option, str(path), *extra, "--instruction", "go left"]
    message = assert_user_error(runner.invoke(app, args), *fragments)
    assert name in message  # names the file


@pytest.mark.parametrize(
    ("where", "fragments"),
    [("missing", ["cannot read", "missing.json"]), ("folder", ["cannot read"])],
)
def test_predict_unreadable_world(run, tmp_path, where, fragments) -> None:
    path = tmp_path / "missing.json" if where == "missing" else tmp_path
    args = ["predict", str(run), "--world", str(path), "--instruction", "go"]
    assert_user_error(runner.invoke(app, args), *fragments)


def test_predict_world_and_scene_both_or_neither(run, tmp_path) -> None:
    world = tmp_path / "w.json"
    world.write_text(GOOD)
    both = [
        "predict",
        str(run),
        "--world",
        str(world),
        "--scene",
        str(world),
        "--instruction",
        "go",
    ]
    assert_user_error(runner.invoke(app, both), "exactly one of --world FILE or --scene FILE")
    neither = ["predict", str(run), "--instruction", "go"]
    assert_user_error(runner.invoke(app, neither), "exactly one of --world FILE or --scene FILE")
    nothing = ["predict", str(run), "--world", str(world)]
    assert_user_error(runner.invoke(app, nothing), "--instruction")


# (name, --instruction value, stdin, fragments)
BAD_INSTRUCTIONS = [
    (
        "empty stdin",
        "-",
        "",
        ["--instruction -", "read no instruction", "one instruction per line"],
    ),
    ("blank stdin", "-", "\n   \n\t\n", ["read no instruction"]),
    ("stdin not UTF-8", "-", b"\xff\xfe move left\n", ["stdin is not UTF-8"]),
    ("empty instruction", "", None, ["--instruction is empty"]),
    ("blank instruction", "   ", None, ["--instruction is empty"]),
]


@pytest.mark.parametrize(
    ("instruction", "stdin", "fragments"),
    [c[1:] for c in BAD_INSTRUCTIONS],
    ids=[c[0] for c in BAD_INSTRUCTIONS],
)
def test_predict_bad_instruction(run, tmp_path, instruction, stdin, fragments) -> None:
    world = tmp_path / "w.json"
    world.write_text(GOOD)
    args = ["predict", str(run), "--world", str(world), "--instruction", instruction]
    message = assert_user_error(runner.invoke(app, args, input=stdin), *fragments)
    assert "max()" not in message


def test_inputs_are_checked_before_the_run_is_loaded(tmp_path) -> None:
    """A bad world is reported as such even when the run folder would fail too."""
    world = tmp_path / "w.json"
    world.write_text("[[true, false, true]]")
    args = ["predict", str(tmp_path / "no-run"), "--world", str(world), "--instruction", "go"]
    assert_user_error(runner.invoke(app, args), "boolean")


def test_predict_good_inputs(run, tmp_path) -> None:
    world = tmp_path / "w.json"
    world.write_text(GOOD)
    one = runner.invoke(app, ["predict", str(run), "--world", str(world), "--instruction", "go"])
    assert one.exit_code == 0, one.output
    assert len(json.loads(one.stdout)["source_probs"]) == 3
    scene = tmp_path / "s.json.gz"
    scene.write_bytes(gzip.compress(_scene([[B], [B, B]]).encode()))
    many = runner.invoke(
        app,
        ["predict", str(run), "--scene", str(scene), "--state", "1", "--instruction", "-"],
        input="move the left block\n\nput it on the stack\n",
    )
    assert many.exit_code == 0, many.output
    rows = [json.loads(line) for line in many.stdout.strip().splitlines()]
    assert len(rows) == 2 and all(len(r["source_probs"]) == 2 for r in rows)


# (serve arguments, fragments): checked before any run folder is read
BAD_SERVE_OPTIONS = [
    (["--body-timeout", "0"], ["--body-timeout", "above 0"]),
    (["--body-timeout", "-5"], ["--body-timeout"]),
    (["--body-timeout", "inf"], ["--body-timeout"]),
    (["--body-timeout", "nan"], ["--body-timeout"]),
    (["--allow-host", "http://demo.example.org"], ["--allow-host", "not a host name"]),
    (["--allow-host", "demo.example.org:8000"], ["not a host name", "without a scheme, port"]),
    (["--allow-host", "ok.example", "--allow-host", "bad name"], ["'bad name'"]),
    (["--host", "not a host!"], ["--host", "not a host name"]),
]


@pytest.mark.parametrize(("args", "fragments"), BAD_SERVE_OPTIONS)
def test_serve_bad_options(tmp_path, args, fragments) -> None:
    result = runner.invoke(app, ["serve", str(tmp_path / "no-run"), *args])
    assert_user_error(result, *fragments)


# ---------------------------------------------------------------- one check, three ways in

SAME_WORLDS = [
    [[True, False, True]],
    [["0.1", "0.0762", "0"]],
    [[1e30, 0.0762, 0]],
    [B, [0, 0.0762]],
    [],
]


@pytest.mark.parametrize("world", SAME_WORLDS)
def test_api_cli_and_server_say_the_same(run, tmp_path, world) -> None:
    with pytest.raises(WorldError) as caught:
        check_world(world)
    expected = str(caught.value)
    mover = BlockMover(load_runs([run]))
    with pytest.raises(WorldError, match=None) as api_error:
        mover.predict(world, "go")
    assert str(api_error.value) == expected
    path = tmp_path / "w.json"
    path.write_text(json.dumps(world))
    args = ["predict", str(run), "--world", str(path), "--instruction", "go"]
    assert_user_error(runner.invoke(app, args), str(path), expected.split(":")[0])
    client = TestClient(create_app(DictPredictor(mover)), base_url="http://localhost")
    answer = client.post("/api/predict", json={"world": world, "instruction": "go"})
    assert answer.status_code == 422 and answer.json()["error"] == expected


def test_a_sentence_given_where_a_run_folder_goes_is_named_and_the_option_shown(tmp_path) -> None:
    world = tmp_path / "w.json"
    world.write_text(GOOD)
    args = ["predict", "--world", str(world), "move the left block to the right"]
    line = assert_user_error(runner.invoke(app, args), "is not a run folder", "--instruction")
    assert "'move the left block to the right'" in line
    # With no sentence anywhere, the message says what to give.
    assert_user_error(runner.invoke(app, ["predict", "--world", str(world)]), "--instruction")
