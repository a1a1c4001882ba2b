"""HTTP API of the web demo (blockmover.serve) against a fake predictor: good requests, every
kind of bad request (each a 4xx with a JSON message, never a 500), predictor failures, scenes."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from blockmover.constants import BLOCK_LENGTH, BOARD_HALF_EXTENT, TABLE_Y
from blockmover.serve import MAX_BODY_BYTES, create_app

SIDE = BLOCK_LENGTH


def world(n: int = 4) -> list[list[float]]:
    return [[-0.9 + 0.09 * i, TABLE_Y, 0.05 * i] for i in range(n)]


SCENES = {
    "dev": [
        {
            "id": "final_2/0/3",
            "world": world(4),
            "instruction": "move the right block up",
            "true_source": 3,
            "true_target": [0.3, TABLE_Y, 0.6],
        },
        {
            "id": "final_2/1/0",
            "world": world(3),
            "instruction": "put it left",
            "true_source": 0,
            "true_target": [-0.8, TABLE_Y, 0.0],
        },
    ],
    "test": [
        {
            "id": "final_9/0/0",
            "world": world(5),
            "instruction": "x",
            "true_source": 1,
            "true_target": [0.0, TABLE_Y, 0.0],
        }
    ],
}


@pytest.fixture()
def predictor(fake_predictor):
    return fake_predictor()


@pytest.fixture()
def client(predictor) -> TestClient:
    return TestClient(create_app(predictor, SCENES), base_url="http://localhost")


def assert_error(response, status: int, *fragments: str) -> str:
    """The response has this status and a JSON body {"error": message} naming the fragments."""
    assert response.status_code == status, (response.status_code, response.text)
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    assert set(body) == {"error"}
    message = body["error"]
    assert isinstance(message, str) and message
    assert "Traceback" not in message
    for fragment in fragments:
        assert fragment.lower() in message.lower(), message
    return message


# ---------------------------------------------------------------- good requests


def test_predict_ok(client: TestClient, predictor) -> None:
    w = world(4)
    r = client.post("/api/predict", json={"world": w, "instruction": "  move the zzfoo block  "})
    assert r.status_code == 200, r.text
    body = r.json()
    for key in ("source", "source_probs", "reference", "reference_probs", "offset", "target"):
        assert key in body
    assert body["source"] == 3
    assert body["target"] == pytest.approx([w[3][0] + SIDE, w[3][1], w[3][2]])
    assert len(body["source_probs"]) == len(body["reference_probs"]) == 4
    assert body["unknown_words"] == ["zzfoo"]
    assert body["source_word_weights"][0] == ["move", 1.0]
    assert isinstance(body["elapsed_ms"], float) and body["elapsed_ms"] >= 0
    # The predictor sees plain floats and the stripped instruction.
    assert predictor.calls == [(w, "move the zzfoo block")]


def test_predict_accepts_integers_charset_and_extra_fields(client: TestClient) -> None:
    body = json.dumps({"world": [[0, 0, 0], [1, 3, -3]], "instruction": "go", "extra": 1})
    r = client.post(
        "/api/predict",
        content=body,
        headers={"content-type": "application/json; charset=utf-8"},
    )
    assert r.status_code == 200, r.text
    assert r.json()["source"] == 1


def test_predict_max_blocks_and_max_instruction_pass(client: TestClient) -> None:
    long_instruction = "  " + "a" * 1000 + "\n"
    r = client.post("/api/predict", json={"world": world(20), "instruction": long_instruction})
    assert r.status_code == 200, r.text


@pytest.mark.parametrize("where", ["fail:nan", "fail:nan-extra"])
def test_non_finite_output_is_not_sent(client: TestClient, where: str) -> None:
    """One policy for non-finite numbers: refused, never replaced by 0.0 or null."""
    r = client.post("/api/predict", json={"world": world(3), "instruction": where})
    assert_error(r, 503, "cannot be sent")


# ---------------------------------------------------------------- bad requests

BAD_BODIES = [
    # (name, body, status, fragments in the message)
    ("world missing", {"instruction": "go"}, 422, ["world"]),
    ("instruction missing", {"world": world(2)}, 422, ["instruction"]),
    ("world not a list", {"world": "blocks", "instruction": "go"}, 422, ["world"]),
    ("empty world", {"world": [], "instruction": "go"}, 422, ["world is empty"]),
    ("too many blocks", {"world": world(21), "instruction": "go"}, 422, ["21 blocks", "20"]),
    ("block not a list", {"world": [[0, 0.1, 0], 5], "instruction": "go"}, 422, ["block 1"]),
    (
        "two coordinates",
        {"world": [[0, 0.1, 0], [0, 0.1]], "instruction": "go"},
        422,
        ["block 1", "3 numbers"],
    ),
    (
        "four coordinates",
        {"world": [[0, 0.1, 0, 1]], "instruction": "go"},
        422,
        ["block 0", "3 numbers"],
    ),
    (
        "string coordinate",
        {"world": [[0, 0.1, 0], [0, 0.1, 0], [0, "up", 0]], "instruction": "go"},
        422,
        ["block 2, y"],
    ),
    ("numeric string", {"world": [["0.5", 0.1, 0]], "instruction": "go"}, 422, ["block 0, x"]),
    ("bool coordinate", {"world": [[0, 0.1, True]], "instruction": "go"}, 422, ["block 0, z"]),
    ("null coordinate", {"world": [[None, 0.1, 0]], "instruction": "go"}, 422, ["block 0, x"]),
    (
        "x off board",
        {"world": [[0, 0.1, 0], [3.5, 0.1, 0]], "instruction": "go"},
        422,
        ["block 1", "x = 3.5"],
    ),
    ("z off board", {"world": [[0, 0.1, -4]], "instruction": "go"}, 422, ["block 0", "z = -4"]),
    ("y negative", {"world": [[0, -0.1, 0]], "instruction": "go"}, 422, ["block 0", "y = -0.1"]),
    ("y too high", {"world": [[0, 3.2, 0]], "instruction": "go"}, 422, ["block 0", "y = 3.2"]),
    ("empty instruction", {"world": world(2), "instruction": ""}, 422, ["instruction is empty"]),
    (
        "blank instruction",
        {"world": world(2), "instruction": " \n\t "},
        422,
        ["instruction is empty"],
    ),
    ("instruction not a string", {"world": world(2), "instruction": 7}, 422, ["instruction"]),
    (
        "instruction too long",
        {"world": world(2), "instruction": "a" * 1001},
        422,
        ["too long", "1001"],
    ),
    ("body is a list", [world(2), "go"], 422, ["JSON object"]),
    ("body is a string", "go", 422, ["JSON object"]),
]


@pytest.mark.parametrize(
    ("body", "status", "fragments"),
    [case[1:] for case in BAD_BODIES],
    ids=[case[0] for case in BAD_BODIES],
)
def test_bad_body(client: TestClient, predictor, body, status, fragments) -> None:
    r = client.post("/api/predict", json=body)
    assert_error(r, status, *fragments)
    assert predictor.calls == []


def test_predictor_block_limit_is_honoured(fake_predictor) -> None:
    client = TestClient(create_app(fake_predictor(max_blocks=5)), base_url="http://localhost")
    assert_error(
        client.post("/api/predict", json={"world": world(6), "instruction": "go"}),
        422,
        "6 blocks",
        "at most 5",
    )
    assert client.post("/api/predict", json={"world": world(5), "instruction": "go"}).is_success


def test_block_limit_never_above_20(fake_predictor) -> None:
    client = TestClient(create_app(fake_predictor(max_blocks=50)), base_url="http://localhost")
    assert client.get("/api/health").json()["max_blocks"] == 20
    assert_error(client.post("/api/predict", json={"world": world(21), "instruction": "go"}), 422)


RAW_BODIES = [
    ("truncated JSON", b'{"world": [[0, 0.1, 0]], "instruction": "go"', 400, ["not valid JSON"]),
    ("not JSON at all", b"world=1&instruction=go", 400, ["not valid JSON"]),
    ("empty body", b"", 400, ["not valid JSON"]),
    ("NaN literal", b'{"world": [[NaN, 0.1, 0]], "instruction": "go"}', 400, ["NaN"]),
    ("Infinity literal", b'{"world": [[0, Infinity, 0]], "instruction": "go"}', 400, ["Infinity"]),
    (
        "overflowing number",
        b'{"world": [[1e999, 0.1, 0]], "instruction": "go"}',
        422,
        ["block 0", "finite"],
    ),
    ("not UTF-8", b'{"world": [], "instruction": "\xff\xfe"}', 400, ["UTF-8"]),
    ("deep nesting", b"[" * 30000 + b"]" * 30000, 400, ["not valid JSON"]),
]


@pytest.mark.parametrize(
    ("raw", "status", "fragments"),
    [case[1:] for case in RAW_BODIES],
    ids=[case[0] for case in RAW_BODIES],
)
def test_bad_raw_body(client: TestClient, raw: bytes, status: int, fragments) -> None:
    r = client.post("/api/predict", content=raw, headers={"content-type": "application/json"})
    assert_error(r, status, *fragments)


@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded", None])
def test_wrong_content_type(client: TestClient, content_type: str | None) -> None:
    body = json.dumps({"world": world(2), "instruction": "go"}).encode()
    headers = {"content-type": content_type} if content_type else {}
    r = client.post("/api/predict", content=body, headers=headers)
    assert_error(r, 415, "application/json")


def test_body_too_large_by_content_length(client: TestClient, predictor) -> None:
    padding = "a" * MAX_BODY_BYTES
    r = client.post("/api/predict", json={"world": world(2), "instruction": "go", "pad": padding})
    assert_error(r, 413, "bytes")
    assert predictor.calls == []


def test_body_too_large_without_content_length(client: TestClient) -> None:
    def chunks():  # a generator body goes out chunked, with no Content-Length header
        yield b'{"world": [[0, 0.1, 0]], "instruction": "'
        for _ in range(80):
            yield b"a" * 1024
        yield b'"}'

    r = client.post("/api/predict", content=chunks(), headers={"content-type": "application/json"})
    assert_error(r, 413, "bytes")


def test_bad_content_length_header(client: TestClient) -> None:
    r = client.post(
        "/api/predict",
        content=b"{}",
        headers={"content-type": "application/json", "content-length": "many"},
    )
    assert r.status_code in (400, 413, 422)  # the HTTP layer may refuse it first
    assert r.status_code != 500


def test_wrong_method_and_unknown_route(client: TestClient) -> None:
    assert_error(client.get("/api/predict"), 405, "GET")
    assert_error(client.get("/api/nothing"), 404, "/api/nothing")


# ---------------------------------------------------------------- predictor failures


def test_predictor_value_error_is_422_with_its_message(client: TestClient) -> None:
    r = client.post("/api/predict", json={"world": world(2), "instruction": "fail:value"})
    assert_error(r, 422, "only takes blocks on the table")


def test_predictor_crash_is_503_without_details(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level("ERROR", logger="blockmover.serve"):
        r = client.post("/api/predict", json={"world": world(2), "instruction": "fail:crash"})
    message = assert_error(r, 503, "model failed")
    assert "secret" not in message
    assert any("secret internal detail" in (rec.exc_text or "") for rec in caplog.records)


def test_predictor_unserialisable_answer_is_503(client: TestClient) -> None:
    r = client.post("/api/predict", json={"world": world(2), "instruction": "fail:type"})
    assert_error(r, 503)


# ---------------------------------------------------------------- health, page, scenes


def test_health(client: TestClient) -> None:
    r = client.get("/api/health")
    assert r.status_code == 200
    assert r.json() == {
        "status": "ok",
        "max_blocks": 20,
        "splits": ["dev", "test"],
        "block_length": BLOCK_LENGTH,
        "table_y": TABLE_Y,
        "board_half_extent": BOARD_HALF_EXTENT,
        "readouts": ["expectation", "most-probable", "grid"],
        "readout": "expectation",  # the predictor's own
        "scenes_note": "",
    }


def test_health_says_why_there_are_no_scenes(fake_predictor) -> None:
    app = create_app(fake_predictor(), None, scenes_note="the data is not at /x")
    with TestClient(app, base_url="http://localhost") as c:
        health = c.get("/api/health").json()
    assert health["splits"] == [] and health["scenes_note"] == "the data is not at /x"


def test_page_and_static_files(client: TestClient) -> None:
    r = client.get("/")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    for element_id in ("board", "instruction", "predict", "result", "error", "split", "example"):
        assert f'id="{element_id}"' in r.text
    assert "default-src 'self'" in r.headers["content-security-policy"]
    assert "http://" not in r.text and "https://" not in r.text  # nothing from the network
    for name, kind in (("app.js", "javascript"), ("style.css", "css")):
        s = client.get(f"/static/{name}")
        assert s.status_code == 200 and kind in s.headers["content-type"]
    assert_error(client.get("/static/missing.js"), 404)


def test_scene_list(client: TestClient) -> None:
    r = client.get("/api/scenes", params={"split": "dev"})
    assert r.status_code == 200
    assert r.json() == {
        "split": "dev",
        "splits": ["dev", "test"],
        "ids": ["final_2/0/3", "final_2/1/0"],
    }
    assert client.get("/api/scenes").json()["split"] == "dev"  # default
    assert client.get("/api/scenes?split=test").json()["ids"] == ["final_9/0/0"]
    assert_error(client.get("/api/scenes?split=train"), 404, "train", "dev, test")


def test_scene_item(client: TestClient) -> None:
    r = client.get("/api/scenes/dev/1")
    assert r.status_code == 200
    body = r.json()
    assert body == {**SCENES["dev"][1], "split": "dev", "index": 1}
    assert_error(client.get("/api/scenes/dev/2"), 404, "out of range")
    assert_error(client.get("/api/scenes/dev/-1"), 404, "out of range")
    assert_error(client.get("/api/scenes/dev/first"), 422, "index")
    assert_error(client.get("/api/scenes/train/0"), 404, "unknown split")


def test_no_scenes(fake_predictor) -> None:
    client = TestClient(create_app(fake_predictor()), base_url="http://localhost")
    assert client.get("/api/health").json()["splits"] == []
    assert client.get("/api/scenes").json() == {"split": None, "splits": [], "ids": []}
    assert_error(client.get("/api/scenes/dev/0"), 404, "unknown split")


def test_loaded_scene_round_trips_through_predict(client: TestClient) -> None:
    scene = client.get("/api/scenes/dev/0").json()
    r = client.post(
        "/api/predict", json={"world": scene["world"], "instruction": scene["instruction"]}
    )
    assert r.status_code == 200
    assert r.json()["source"] == scene["true_source"]


def test_predictions_run_on_one_thread_at_one_intra_op_thread(fake_predictor) -> None:
    """Every request's prediction runs on the same dedicated thread (models are not assumed
    thread-safe), which torch runs at one intra-op thread; the caller's setting is untouched."""
    import threading

    import torch

    seen: list[tuple[int, int]] = []

    class Recording(fake_predictor):
        def predict(self, world: list[list[float]], instruction: str) -> dict:
            seen.append((threading.get_ident(), torch.get_num_threads()))
            return super().predict(world, instruction)

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        client = TestClient(create_app(Recording()), base_url="http://localhost")
        for text in ("move the right block up", "put it left", "move it"):
            r = client.post("/api/predict", json={"world": world(3), "instruction": text})
            assert r.status_code == 200
        assert len(seen) == 3
        assert len({ident for ident, _ in seen}) == 1
        assert seen[0][0] != threading.get_ident()
        assert all(threads == 1 for _, threads in seen)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
