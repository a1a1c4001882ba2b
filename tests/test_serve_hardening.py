"""The demo server against hostile or careless clients, in process: bad bodies and text, the
Host check against DNS rebinding, and an OpenAPI schema that says exactly what the server
answers. (A Schemathesis fuzz of it: test_serve_fuzz.py; a real `serve`: test_serve_live.py.)"""

from __future__ import annotations

import json

import pytest
from conftest import FakePredictor
from fastapi.testclient import TestClient
from test_serve_api import SCENES, assert_error

from blockmover.constants import MAX_BLOCKS, TABLE_Y, WORLD_LIMITS
from blockmover.serve import LOOPBACK_HOSTS, allowed_hosts, create_app
from blockmover.serve.app import host_name

B = [0.0, TABLE_Y, 0.0]


@pytest.fixture()
def predictor() -> FakePredictor:
    return FakePredictor()


@pytest.fixture()
def client(predictor: FakePredictor) -> TestClient:
    return TestClient(create_app(predictor, SCENES), base_url="http://localhost")


def post_raw(client: TestClient, raw: bytes, content_type: str = "application/json"):
    return client.post("/api/predict", content=raw, headers={"content-type": content_type})


# ---------------------------------------------------------------- bodies

# (name, body, status, fragments in the message)
BAD_BODIES = [
    (
        "booleans",
        {"world": [[True, False, True]], "instruction": "go"},
        422,
        ["block 0, x", "boolean"],
    ),
    (
        "numeric strings",
        {"world": [["0.1", "0.0762", "0"]], "instruction": "go"},
        422,
        ["block 0, x", "string"],
    ),
    ("1e30 x", {"world": [[1e30, 0.1, 0]], "instruction": "go"}, 422, ["x = 1e+30", "at most 3 m"]),
    ("-1e30 z", {"world": [B, [0, 0.1, -1e30]], "instruction": "go"}, 422, ["block 1, z = -1e+30"]),
    ("1e30 y", {"world": [[0, 1e30, 0]], "instruction": "go"}, 422, ["y = 1e+30", "0 to 3 m"]),
    (
        "nested coordinate",
        {"world": [[[0], 0.1, 0]], "instruction": "go"},
        422,
        ["block 0, x", "list"],
    ),
    (
        "dict coordinate",
        {"world": [[0, {"y": 1}, 0]], "instruction": "go"},
        422,
        ["block 0, y", "dict"],
    ),
    (
        "block a dict",
        {"world": [{"x": 0, "y": 0, "z": 0}], "instruction": "go"},
        422,
        ["block 0", "3 numbers"],
    ),
    ("world null", {"world": None, "instruction": "go"}, 422, ["list of blocks", "NoneType"]),
    ("world a dict", {"world": {"0": B}, "instruction": "go"}, 422, ["list of blocks", "dict"]),
    ("world a number", {"world": 3, "instruction": "go"}, 422, ["list of blocks"]),
    ("world flat", {"world": B, "instruction": "go"}, 422, ["block 0", "3 numbers"]),
    ("1000 blocks", {"world": [B] * 1000, "instruction": "go"}, 422, ["1000 blocks", "at most 20"]),
    ("instruction null", {"world": [B], "instruction": None}, 422, ["instruction", "string"]),
    ("instruction a list", {"world": [B], "instruction": ["go"]}, 422, ["instruction", "string"]),
    ("instruction a bool", {"world": [B], "instruction": True}, 422, ["instruction", "string"]),
    ("instruction an object", {"world": [B], "instruction": {"t": "go"}}, 422, ["instruction"]),
    (
        "ideographic space only",
        {"world": [B], "instruction": "\u3000\u2003\x1c"},
        422,
        ["instruction is empty"],
    ),
    ("1001 emoji", {"world": [B], "instruction": "\U0001f600" * 1001}, 422, ["too long", "1001"]),
    ("empty object", {}, 422, ["world", "instruction", "required"]),
    ("both wrong", {"world": "w", "instruction": 1}, 422, ["list of blocks", "instruction"]),
    ("body null", None, 422, ["JSON object"]),
    ("body a number", 5, 422, ["JSON object"]),
    ("body true", True, 422, ["JSON object"]),
]


@pytest.mark.parametrize(
    ("body", "status", "fragments"), [c[1:] for c in BAD_BODIES], ids=[c[0] for c in BAD_BODIES]
)
def test_bad_body(client: TestClient, predictor: FakePredictor, body, status, fragments) -> None:
    r = client.post(
        "/api/predict", content=json.dumps(body), headers={"content-type": "application/json"}
    )
    assert_error(r, status, *fragments)
    assert predictor.calls == []


# Raw JSON text: lone surrogates are JSON escapes, so they arrive as valid UTF-8 bytes.
LONE_SURROGATES = [
    ("high alone", r'"move \ud800 left"', "U+D800", 5),
    ("low alone", r'"move \udc00 left"', "U+DC00", 5),
    ("at the start", r'"\udfff"', "U+DFFF", 0),
    ("at the end", r'"go left\udbff"', "U+DBFF", 7),
    ("pair reversed", r'"go \ude00\ud83d"', "U+DE00", 3),
    ("high then text", r'"\ud83dx"', "U+D83D", 0),
]


@pytest.mark.parametrize(
    ("text", "code", "at"), [c[1:] for c in LONE_SURROGATES], ids=[c[0] for c in LONE_SURROGATES]
)
def test_lone_surrogate_is_422_naming_it(client: TestClient, predictor, text, code, at) -> None:
    """Chosen over cleaning the text: a lone surrogate is not Unicode text, the client's encoder
    is broken, and the answer would echo words the client never sent."""
    raw = b'{"world": [[0, 0.0762, 0]], "instruction": ' + text.encode() + b"}"
    assert_error(post_raw(client, raw), 422, "lone surrogate", code, f"character {at}")
    assert predictor.calls == []


def test_surrogate_pair_is_text(client: TestClient) -> None:
    raw = rb'{"world": [[0, 0.0762, 0]], "instruction": "move \ud83d\ude00 zzsmile left"}'
    r = post_raw(client, raw)
    assert r.status_code == 200, r.text
    assert r.json()["source"] == 0


def test_long_astral_instruction_is_counted_in_characters(client: TestClient) -> None:
    r = client.post("/api/predict", json={"world": [B], "instruction": "\U0001f600" * 1000})
    assert r.status_code == 200, r.text


RAW_BODIES = [
    (
        "-Infinity literal",
        b'{"world": [[0, 0.1, -Infinity]], "instruction": "go"}',
        400,
        ["-Infinity"],
    ),
    (
        "trailing garbage",
        b'{"world": [[0, 0.1, 0]], "instruction": "go"} x',
        400,
        ["not valid JSON", "Extra data"],
    ),
    ("two objects", b'{"instruction": "go"}{"instruction": "go"}', 400, ["not valid JSON"]),
    (
        "byte order mark",
        b'\xef\xbb\xbf{"world": [[0, 0.1, 0]], "instruction": "go"}',
        400,
        ["not valid JSON", "BOM"],
    ),
    ("UTF-16", '{"world": [[0, 0.1, 0]], "instruction": "go"}'.encode("utf-16"), 400, ["UTF-8"]),
    (
        "encoded surrogate",
        b'{"world": [[0, 0.1, 0]], "instruction": "\xed\xa0\x80"}',
        400,
        ["UTF-8"],
    ),
    (
        "1e999 height",
        b'{"world": [[0, 1e999, 0]], "instruction": "go"}',
        422,
        ["block 0, y", "finite"],
    ),
    (
        "400-digit number",
        b'{"world": [[1' + b"0" * 400 + b', 0.1, 0]], "instruction": "go"}',
        422,
        ["block 0, x", "finite"],
    ),
    (
        "5000-digit number",
        b'{"world": [[1' + b"0" * 5000 + b', 0.1, 0]], "instruction": "go"}',
        400,
        ["not valid JSON"],
    ),
    (
        "100k nested brackets",
        b'{"world": ' + b"[" * 100_000 + b"]" * 100_000 + b', "instruction": "go"}',
        413,
        ["bytes"],
    ),
    (
        "20k nested in world",
        b'{"world": ' + b"[" * 20_000 + b"]" * 20_000 + b', "instruction": "go"}',
        400,
        ["nested too deeply"],
    ),
    ("single quotes", b"{'world': [[0, 0.1, 0]], 'instruction': 'go'}", 400, ["not valid JSON"]),
]


@pytest.mark.parametrize(
    ("raw", "status", "fragments"), [c[1:] for c in RAW_BODIES], ids=[c[0] for c in RAW_BODIES]
)
def test_bad_raw_body(client: TestClient, raw: bytes, status: int, fragments) -> None:
    assert_error(post_raw(client, raw), status, *fragments)


@pytest.mark.parametrize(
    "content_type", ["multipart/form-data; boundary=x", "text/json", "application/xml", "json", ""]
)
def test_not_json_is_415(client: TestClient, content_type: str) -> None:
    body = json.dumps({"world": [B], "instruction": "go"}).encode()
    assert_error(post_raw(client, body, content_type), 415, "application/json")


@pytest.mark.parametrize(
    "content_type", ["APPLICATION/JSON", "application/json;charset=UTF-8", "application/ld+json"]
)
def test_json_media_types_are_accepted(client: TestClient, content_type: str) -> None:
    body = json.dumps({"world": [B], "instruction": "go"}).encode()
    assert post_raw(client, body, content_type).status_code == 200


@pytest.mark.parametrize("length", ["-1", "1e3", "+2", "0x10"])
def test_malformed_content_length(client: TestClient, length: str) -> None:
    r = client.post(
        "/api/predict",
        content=b"{}",
        headers={"content-type": "application/json", "content-length": length},
    )
    assert_error(r, 400, "Content-Length")


@pytest.mark.parametrize("timeout", [0, -1, float("nan")])
def test_body_timeout_must_be_positive(timeout: float) -> None:
    with pytest.raises(ValueError, match="body timeout"):
        create_app(FakePredictor(), body_timeout=timeout)


# ---------------------------------------------------------------- the Host check

REFUSED_HOSTS = [
    "evil.example",
    "evil.example:8000",
    "localhost.evil.example",
    "127.0.0.1.nip.io",
    "127.0.0.2",
    "0.0.0.0:8000",
    "[::2]:8000",
    "[::ffff:127.0.0.1]",
    "testserver",
    "localhost:8000@evil.example",
]


@pytest.mark.parametrize("host", REFUSED_HOSTS)
@pytest.mark.parametrize("route", ["/api/predict", "/api/health", "/", "/static/app.js"])
def test_other_hosts_get_400(client: TestClient, predictor, host: str, route: str) -> None:
    headers = {"host": host, "content-type": "application/json"}
    if route == "/api/predict":
        r = client.post(
            route, content=json.dumps({"world": [B], "instruction": "go"}), headers=headers
        )
    else:
        r = client.get(route, headers=headers)
    assert_error(r, 400, "does not answer to the Host", host, "--allow-host")
    assert predictor.calls == []


def test_no_host_header_is_400(client: TestClient) -> None:
    assert_error(client.get("/api/health", headers={"host": ""}), 400, "no Host header")


@pytest.mark.parametrize(
    "host",
    [
        "localhost",
        "localhost:8000",
        "LOCALHOST:1",
        "localhost.",
        "127.0.0.1",
        "127.0.0.1:65535",
        "[::1]",
        "[::1]:8000",
    ],
)
def test_loopback_names_on_any_port(client: TestClient, host: str) -> None:
    assert client.get("/api/health", headers={"host": host}).status_code == 200


def test_allowed_names_are_added_not_replacing_loopback() -> None:
    hosts = allowed_hosts("192.168.1.5", ["Demo.Example.org", "fe80::1"])
    assert hosts == (*LOOPBACK_HOSTS, "192.168.1.5", "demo.example.org", "[fe80::1]")
    client = TestClient(create_app(FakePredictor(), hosts=hosts), base_url="http://localhost")
    for good in ("demo.example.org:8000", "192.168.1.5:8000", "[fe80::1]:80", "localhost"):
        assert client.get("/api/health", headers={"host": good}).status_code == 200, good
    assert_error(
        client.get("/api/health", headers={"host": "other.example.org"}), 400, "demo.example.org"
    )


@pytest.mark.parametrize(
    ("bind", "expected"),
    [
        ("127.0.0.1", LOOPBACK_HOSTS),
        ("localhost", LOOPBACK_HOSTS),
        ("::1", LOOPBACK_HOSTS),
        ("0.0.0.0", LOOPBACK_HOSTS),
        ("::", LOOPBACK_HOSTS),
        ("10.0.0.7", (*LOOPBACK_HOSTS, "10.0.0.7")),
        ("box.lan", (*LOOPBACK_HOSTS, "box.lan")),
    ],
)
def test_a_bind_address_adds_its_own_name(bind: str, expected) -> None:
    assert allowed_hosts(bind) == expected


@pytest.mark.parametrize(
    "name",
    ["http://demo.example.org", "demo.example.org:8000", "demo/x", "a b", "", "-x.org", "[not-ip]"],
)
def test_allow_host_takes_only_names(name: str) -> None:
    with pytest.raises(ValueError, match="not a host name or IP address"):
        host_name(name)


# ---------------------------------------------------------------- the schema says what it does


@pytest.fixture()
def openapi(client: TestClient) -> dict:
    r = client.get("/openapi.json")
    assert r.status_code == 200
    return r.json()


def test_schema_lists_every_error_answer(openapi: dict) -> None:
    paths = openapi["paths"]
    expected = {
        ("/api/predict", "post"): {"200", "400", "408", "413", "415", "422", "503"},
        ("/api/scenes", "get"): {"200", "400", "404", "422"},
        ("/api/scenes/{split}/{index}", "get"): {"200", "400", "404", "422"},
        ("/api/health", "get"): {"200", "400"},
    }
    for (path, method), statuses in expected.items():
        responses = paths[path][method]["responses"]
        assert set(responses) == statuses, (path, set(responses))
        for status in statuses - {"200"}:
            schema = responses[status]["content"]["application/json"]["schema"]
            assert schema == {"$ref": "#/components/schemas/ErrorResponse"}
    assert "HTTPValidationError" not in json.dumps(openapi)  # FastAPI's 422 shape is not ours


def test_schema_states_the_world_limits(openapi: dict) -> None:
    world = openapi["components"]["schemas"]["PredictRequest"]["properties"]["world"]
    assert (world["minItems"], world["maxItems"]) == (1, MAX_BLOCKS)
    x, y, z = world["items"]["prefixItems"]
    assert (x["minimum"], x["maximum"]) == WORLD_LIMITS["x"]
    assert (y["minimum"], y["maximum"]) == WORLD_LIMITS["y"]
    assert (z["minimum"], z["maximum"]) == WORLD_LIMITS["z"]
    assert {x["type"], y["type"], z["type"]} == {"number"}  # JSON booleans and strings are not
    assert world["items"]["items"] is False and world["items"]["minItems"] == 3


def test_schema_block_limit_is_the_predictors() -> None:
    client = TestClient(create_app(FakePredictor(max_blocks=5)), base_url="http://localhost")
    schema = client.get("/openapi.json").json()
    assert schema["components"]["schemas"]["PredictRequest"]["properties"]["world"]["maxItems"] == 5


def _request_validator(openapi: dict):
    jsonschema_rs = pytest.importorskip("jsonschema_rs")  # ships with schemathesis
    schema = dict(openapi["components"]["schemas"]["PredictRequest"])
    return jsonschema_rs.Draft202012Validator(schema)


SCHEMA_CASES = [
    # (world, instruction, valid by the schema == accepted by the server)
    ([], "go", False),
    ([B] * 21, "go", False),
    ([[True, False, True]], "go", False),
    ([["0.1", "0.0762", "0"]], "go", False),
    ([[1e30, 0.1, 0]], "go", False),
    ([[0, -0.01, 0]], "go", False),
    ([[0, 0.1]], "go", False),
    ([B], "", False),
    ([B], " \t\u3000\x1c ", False),
    ([B], "a" * 1001, False),
    ([B], "  " + "a" * 1000 + "\n", True),
    ([B], " a ", True),
    ([[3, 3, -3]] * 20, "x", True),
    ([[0, 0, 0]], "\U0001f600" * 1000, True),
]


@pytest.mark.parametrize(("world_", "instruction", "valid"), SCHEMA_CASES)
def test_schema_and_server_agree(client, openapi, world_, instruction, valid: bool) -> None:
    body = {"world": world_, "instruction": instruction}
    assert _request_validator(openapi).is_valid(body) is valid
    status = client.post("/api/predict", json=body).status_code
    assert status == (200 if valid else 422)
