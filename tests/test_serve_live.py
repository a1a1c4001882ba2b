"""A real `blockmover serve` (uvicorn on 127.0.0.1, a free port, a tiny untrained run folder),
started and ended by these tests: a stalled body times out with 408, a client that leaves
mid-body leaves no traceback in the log, the Host check holds on the wire, and 16 clients x 25
requests all get 200 and the single-client answer."""

from __future__ import annotations

import http.client
import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from toys import SENTENCES, tiny_config

from blockmover.checkpoint import BEST, save_weights
from blockmover.config import config_to_dict
from blockmover.constants import TABLE_Y
from blockmover.data import Vocab
from blockmover.model import build_model

BODY_TIMEOUT = 1.0
STARTUP_SECONDS = 120


def write_untrained_run(folder: Path, name: str = "full") -> Path:
    """A run folder holding a tiny untrained model, as `train` writes its weights."""
    cfg = tiny_config(name)
    vocab = Vocab.build(SENTENCES)
    model = build_model(cfg.model, len(vocab)).eval()
    meta = {"config": config_to_dict(cfg), "vocab": vocab.to_list(), "epoch": 0}
    folder.mkdir(parents=True, exist_ok=True)
    save_weights(folder / BEST, model, meta)
    return folder


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, port: int, log: Path) -> None:
        self.port, self.log = port, log

    def request(self, method: str, path: str, body: dict | None = None, host: str | None = None):
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        headers = {"content-type": "application/json"} if body is not None else {}
        if host is not None:
            headers["host"] = host
        conn.request(method, path, json.dumps(body) if body is not None else None, headers)
        response = conn.getresponse()
        data = response.read()
        conn.close()
        return response.status, json.loads(data) if data else None

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")


@contextmanager
def serving(args: list[str], folder: Path) -> Iterator[Server]:
    """`blockmover serve ARGS` on a free loopback port until the block ends."""
    port, log = _free_port(), folder / "serve.log"
    command = [sys.executable, "-m", "blockmover.cli", "serve", *args, "--port", str(port)]
    with log.open("wb") as sink:
        process = subprocess.Popen(command, stdout=sink, stderr=subprocess.STDOUT)
    live = Server(port, log)
    try:
        deadline = time.monotonic() + STARTUP_SECONDS
        while True:
            if process.poll() is not None:
                pytest.fail(f"serve exited with {process.returncode}:\n{live.log_text()}")
            try:
                if live.request("GET", "/api/health")[0] == 200:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"serve did not answer within {STARTUP_SECONDS} s:\n{live.log_text()}")
            time.sleep(0.2)
        yield live
    finally:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.fixture(scope="module")
def server(tmp_path_factory, data_dir):
    folder = tmp_path_factory.mktemp("live")
    run = write_untrained_run(folder / "run")
    args = [str(run), "--body-timeout", str(BODY_TIMEOUT), "--allow-host", "demo.test"]
    with serving([*args, "--data-dir", str(data_dir), "--device", "cpu"], folder) as live:
        yield live


WORLD = [[-0.3, TABLE_Y, 0.4], [0.25, TABLE_Y, 0.4], [0.25, 3 * TABLE_Y, 0.4], [0.0, TABLE_Y, -0.5]]


def _raw(port: int, head: bytes, body: bytes) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.sendall(head + body)
    return sock


STALLED_HEAD = (
    b"POST /api/predict HTTP/1.1\r\nHost: 127.0.0.1\r\n"
    b"Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n"
)


def test_a_stalled_body_times_out_with_408(server: Server) -> None:
    began = time.monotonic()
    with _raw(server.port, STALLED_HEAD, b'{"world": ') as sock:
        answer = b""
        while b"\r\n\r\n" not in answer or not answer.rstrip().endswith(b"}"):
            chunk = sock.recv(65536)
            if not chunk:
                break
            answer += chunk
        elapsed = time.monotonic() - began
        assert sock.recv(1) == b""  # the server closed the connection
    head, _, body = answer.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 408"), answer
    assert b"connection: close" in head.lower()
    message = json.loads(body)["error"]
    assert "did not arrive within 1 s" in message and "10 of 1000 bytes" in message
    assert BODY_TIMEOUT * 0.9 <= elapsed < BODY_TIMEOUT + 5, elapsed


def test_a_client_that_leaves_mid_body_leaves_no_traceback(server: Server) -> None:
    for _ in range(3):
        _raw(server.port, STALLED_HEAD, b'{"world": ').close()
    time.sleep(BODY_TIMEOUT + 0.5)  # past the timeout too: nobody is left to answer
    assert server.request("GET", "/api/health")[0] == 200  # still serving
    log = server.log_text()
    assert "Traceback" not in log and "ClientDisconnect" not in log, log


def test_host_check_on_the_wire(server: Server) -> None:
    status, body = server.request("GET", "/api/health", host="rebound.example")
    assert status == 400 and "rebound.example" in body["error"]
    assert server.request("GET", "/api/health", host=f"demo.test:{server.port}")[0] == 200
    assert server.request("GET", "/api/health", host=f"localhost:{server.port}")[0] == 200


def test_lone_surrogate_on_the_wire(server: Server) -> None:
    status, body = server.request(
        "POST", "/api/predict", {"world": WORLD, "instruction": "move \ud800 left"}
    )
    assert status == 422 and "lone surrogate" in body["error"]


CLIENTS, REQUESTS = 16, 25


def test_sixteen_clients_get_the_single_client_answer(server: Server) -> None:
    bodies = [
        {"world": WORLD[: 2 + i % 3], "instruction": f"{SENTENCES[i % len(SENTENCES)]} {i}"}
        for i in range(CLIENTS)
    ]

    def answer(result: dict) -> dict:
        return {k: v for k, v in result.items() if k != "elapsed_ms"}

    expected = []
    for body in bodies:
        status, result = server.request("POST", "/api/predict", body)
        assert status == 200, result
        expected.append(answer(result))
    failures: list[str] = []

    def client(i: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
        try:
            for k in range(REQUESTS):
                conn.request(
                    "POST",
                    "/api/predict",
                    json.dumps(bodies[i]),
                    {"content-type": "application/json"},
                )
                response = conn.getresponse()
                result = json.loads(response.read())
                if response.status != 200 or answer(result) != expected[i]:
                    failures.append(f"client {i} request {k}: {response.status} {result}")
        except Exception as e:  # reported below with the client's number
            failures.append(f"client {i}: {e!r}")
        finally:
            conn.close()

    threads = [threading.Thread(target=client, args=(i,)) for i in range(CLIENTS)]
    began = time.monotonic()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=max(0.1, 90 - (time.monotonic() - began)))
    assert not any(t.is_alive() for t in threads), "clients still waiting after 90 s"
    assert failures == [], failures[:5]


def test_shipped_weights_serve_without_data(tmp_path) -> None:
    """A fresh install: no run folder, no data; the page gets its built-in world and the reason."""
    empty = tmp_path / "no-data"
    empty.mkdir()
    with serving(["--data-dir", str(empty), "--device", "cpu"], tmp_path) as live:
        status, health = live.request("GET", "/api/health")
        assert status == 200 and health["splits"] == []
        assert "devset_blank.json.gz" in health["scenes_note"]
        status, body = live.request(
            "POST", "/api/predict", {"world": WORLD, "instruction": "move the left block"}
        )
        assert status == 200 and len(body["source_probs"]) == len(WORLD)
