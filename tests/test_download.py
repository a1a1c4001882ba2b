"""Tests for blockmover.download against a local HTTP server on 127.0.0.1 (no internet)."""

from __future__ import annotations

import functools
import hashlib
import http.server
import shutil
import socket
import threading
import urllib.request
from pathlib import Path

import pytest

from blockmover import download
from blockmover.download import DATA_FILES, DataError, data_dir, data_file

NAME = "devset_blank.json.gz"  # small; its real checksum is pinned in DATA_FILES


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):
        pass


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch, tmp_path):
    for var in ("BLOCKMOVER_DATA", "BLOCKMOVER_DATA_URL"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("BLOCKMOVER_CACHE", str(tmp_path / "cache"))
    download._verified.clear()
    yield
    download._verified.clear()


@pytest.fixture
def served(tmp_path, monkeypatch):
    """A folder served over HTTP on 127.0.0.1; BLOCKMOVER_DATA_URL points at it."""
    root = tmp_path / "served"
    root.mkdir()
    handler = functools.partial(_QuietHandler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(
        target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
    )
    thread.start()
    monkeypatch.setenv("BLOCKMOVER_DATA_URL", f"http://127.0.0.1:{server.server_address[1]}/")
    yield root
    server.shutdown()
    server.server_close()
    thread.join(5)


def _cache() -> Path:
    folder, is_cache = data_dir(None)
    assert is_cache
    return folder


@pytest.fixture
def real(data_dir) -> Path:
    """The real data folder (the test skips where it is absent)."""
    return data_dir


def _corrupt_copy(real: Path, dst: Path) -> None:
    data = bytearray((real / NAME).read_bytes())
    data[len(data) // 2] ^= 0xFF
    dst.write_bytes(bytes(data))


def test_pins_match_shared_data(real):
    assert set(DATA_FILES) == {p.name for p in real.glob("*.json.gz")}
    for name, digest in DATA_FILES.items():
        assert hashlib.sha256((real / name).read_bytes()).hexdigest() == digest


def test_data_dir_resolution(tmp_path, monkeypatch):
    assert data_dir(None) == (tmp_path / "cache" / "bisk2016", True)
    monkeypatch.setenv("BLOCKMOVER_DATA", str(tmp_path / "env"))
    assert data_dir(None) == (tmp_path / "env", False)
    assert data_dir(tmp_path / "arg") == (tmp_path / "arg", False)
    assert data_dir(str(tmp_path / "arg")) == (tmp_path / "arg", False)


def test_download_into_empty_cache(served, real):
    shutil.copyfile(real / NAME, served / NAME)
    path = data_file(NAME, progress=False)
    assert path == _cache() / NAME
    assert path.read_bytes() == (real / NAME).read_bytes()
    assert sorted(p.name for p in _cache().iterdir()) == [NAME]
    # a second call finds the verified copy and does not download again
    (served / NAME).unlink()
    assert data_file(NAME) == path


def test_download_with_progress_bar(served, capsys, real):
    shutil.copyfile(real / NAME, served / NAME)
    path = data_file(NAME, progress=True)
    assert path.read_bytes() == (real / NAME).read_bytes()
    assert capsys.readouterr().out == ""  # progress goes to stderr only


def test_corrupt_download_leaves_nothing(served, real):
    _corrupt_copy(real, served / NAME)
    with pytest.raises(DataError) as err:
        data_file(NAME, progress=False)
    msg = str(err.value)
    assert NAME in msg and "sha256" in msg and "--data-dir" in msg
    assert list(_cache().iterdir()) == []


def test_http_404(served):
    with pytest.raises(DataError) as err:
        data_file(NAME, progress=False)
    msg = str(err.value)
    assert NAME in msg and "404" in msg and "offline" in msg
    assert list(_cache().iterdir()) == []


def test_no_server(monkeypatch):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("BLOCKMOVER_DATA_URL", f"http://127.0.0.1:{port}/")
    with pytest.raises(DataError) as err:
        data_file(NAME, progress=False)
    msg = str(err.value)
    assert NAME in msg
    assert f"http://127.0.0.1:{port}/{NAME}" in msg
    assert "offline" in msg and "--data-dir" in msg and "BLOCKMOVER_DATA" in msg
    assert not (_cache() / NAME).exists()
    assert list(_cache().iterdir()) == []


def test_interrupted_download_leaves_nothing(monkeypatch):
    class Interrupting:
        headers: dict[str, str] = {}

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def __init__(self):
            self.calls = 0

        def read(self, n):
            self.calls += 1
            if self.calls > 1:
                raise KeyboardInterrupt
            return b"x" * n

    monkeypatch.setattr(urllib.request, "urlopen", lambda url, timeout: Interrupting())
    with pytest.raises(KeyboardInterrupt):
        data_file(NAME, progress=False)
    assert list(_cache().iterdir()) == []


def test_corrupt_cache_file_replaced(served, real):
    shutil.copyfile(real / NAME, served / NAME)
    cache = _cache()
    cache.mkdir(parents=True)
    _corrupt_copy(real, cache / NAME)
    path = data_file(NAME, progress=False)
    assert path == cache / NAME
    assert path.read_bytes() == (real / NAME).read_bytes()
    assert sorted(p.name for p in cache.iterdir()) == [NAME]


def test_cache_missing_and_download_off():
    with pytest.raises(DataError, match=NAME):
        data_file(NAME, download=False)


def test_explicit_dir_good(tmp_path, monkeypatch, real):
    calls = []
    user = tmp_path / "user"
    user.mkdir()
    shutil.copyfile(real / NAME, user / NAME)
    orig = hashlib.sha256
    monkeypatch.setattr(download.hashlib, "sha256", lambda: calls.append(1) or orig())
    assert data_file(NAME, user) == user / NAME
    assert data_file(NAME, str(user)) == user / NAME
    assert len(calls) == 1  # verification is remembered per (path, mtime, size)
    monkeypatch.setenv("BLOCKMOVER_DATA", str(user))
    assert data_file(NAME) == user / NAME


def test_explicit_dir_missing_file(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    with pytest.raises(DataError) as err:
        data_file(NAME, user)
    msg = str(err.value)
    assert NAME in msg and str(user) in msg and "--data-dir" in msg
    assert not list(user.iterdir())  # a user folder is never written to


def test_explicit_dir_missing_folder(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        data_file(NAME, tmp_path / "nope")


def test_env_dir_corrupt(tmp_path, monkeypatch, real):
    user = tmp_path / "user"
    user.mkdir()
    _corrupt_copy(real, user / NAME)
    monkeypatch.setenv("BLOCKMOVER_DATA", str(user))
    with pytest.raises(DataError) as err:
        data_file(NAME)
    msg = str(err.value)
    assert NAME in msg and "corrupt or a different version" in msg
    assert (user / NAME).exists()  # the user's file is left alone


def test_explicit_dir_corrupt(tmp_path, real):
    user = tmp_path / "user"
    user.mkdir()
    _corrupt_copy(real, user / NAME)
    with pytest.raises(DataError) as err:
        data_file(NAME, user)
    msg = str(err.value)
    assert NAME in msg and "corrupt or a different version" in msg
    assert DATA_FILES[NAME] in msg


def test_unknown_name():
    with pytest.raises(DataError) as err:
        data_file("nope.json.gz")
    msg = str(err.value)
    assert "nope.json.gz" in msg
    for name in DATA_FILES:
        assert name in msg
