"""Tests for blockmover.download against a local HTTP server on 127.0.0.1 (no internet).

The real files come from the `data_dir` fixture; without them the tests that need them skip.
"""

from __future__ import annotations

import functools
import hashlib
import http.server
import shutil
import socket
import threading
from pathlib import Path

import pooch
import pytest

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


@pytest.fixture
def real(data_dir) -> Path:
    """The folder of the real, pinned files (skips when absent)."""
    return data_dir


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


def _corrupt_copy(src: Path, dst: Path) -> None:
    data = bytearray(src.read_bytes())
    data[len(data) // 2] ^= 0xFF
    dst.write_bytes(bytes(data))


def test_pins_match_shared_data(real):
    found = {p.name for p in real.glob("*.json.gz")}
    assert {"trainset_blank.json.gz", "devset_blank.json.gz", "testset_blank.json.gz"} <= found
    for name in found & set(DATA_FILES):
        assert hashlib.sha256((real / name).read_bytes()).hexdigest() == DATA_FILES[name]


def test_data_dir_resolution(tmp_path, monkeypatch):
    assert data_dir(None) == (tmp_path / "cache" / "bisk2016", True)
    monkeypatch.setenv("BLOCKMOVER_DATA", str(tmp_path / "env"))
    assert data_dir(None) == (tmp_path / "env", False)
    assert data_dir(tmp_path / "arg") == (tmp_path / "arg", False)
    assert data_dir(str(tmp_path / "arg")) == (tmp_path / "arg", False)


def test_download_into_empty_cache(served, real, capsys):
    shutil.copyfile(real / NAME, served / NAME)
    path = data_file(NAME, progress=True)
    assert path == _cache() / NAME
    assert path.read_bytes() == (real / NAME).read_bytes()
    assert sorted(p.name for p in _cache().iterdir()) == [NAME]
    assert capsys.readouterr().out == ""  # progress goes to stderr only
    # a second call finds the verified copy and does not download again
    (served / NAME).unlink()
    assert data_file(NAME, progress=False) == path


def test_corrupt_download_leaves_nothing(served, real):
    _corrupt_copy(real / NAME, served / NAME)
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
    assert f"http://127.0.0.1:{port}/{NAME}" in msg
    assert "offline" in msg and "--data-dir" in msg and "BLOCKMOVER_DATA" in msg
    assert not _cache().exists() or list(_cache().iterdir()) == []


def test_interrupted_download_leaves_nothing(monkeypatch):
    def interrupted(self, url, output_file, pooch_instance, check_only=False):
        Path(output_file).write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(pooch.HTTPDownloader, "__call__", interrupted)
    with pytest.raises(KeyboardInterrupt):
        data_file(NAME, progress=False)
    assert list(_cache().iterdir()) == []


def test_corrupt_cache_file_replaced(served, real):
    shutil.copyfile(real / NAME, served / NAME)
    cache = _cache()
    cache.mkdir(parents=True)
    _corrupt_copy(real / NAME, cache / NAME)
    path = data_file(NAME, progress=False)
    assert path == cache / NAME
    assert path.read_bytes() == (real / NAME).read_bytes()
    assert sorted(p.name for p in cache.iterdir()) == [NAME]


def test_explicit_dir_good(tmp_path, monkeypatch, real):
    user = tmp_path / "user"
    user.mkdir()
    shutil.copyfile(real / NAME, user / NAME)
    assert data_file(NAME, user) == user / NAME
    assert data_file(NAME, str(user)) == user / NAME
    monkeypatch.setenv("BLOCKMOVER_DATA", str(user))
    assert data_file(NAME) == user / NAME


def test_explicit_dir_missing_file(tmp_path, served):
    user = tmp_path / "user"
    user.mkdir()
    (served / NAME).write_bytes(b"never fetched into a folder the user named")
    with pytest.raises(DataError) as err:
        data_file(NAME, user)
    msg = str(err.value)
    assert NAME in msg and str(user) in msg and "--data-dir" in msg
    assert not list(user.iterdir())  # a user folder is never written to


def test_explicit_dir_missing_folder(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        data_file(NAME, tmp_path / "nope")


@pytest.mark.parametrize("by_env", [False, True])
def test_user_dir_corrupt(tmp_path, monkeypatch, real, by_env):
    user = tmp_path / "user"
    user.mkdir()
    _corrupt_copy(real / NAME, user / NAME)
    before = (user / NAME).read_bytes()
    if by_env:
        monkeypatch.setenv("BLOCKMOVER_DATA", str(user))
    with pytest.raises(DataError) as err:
        data_file(NAME, None if by_env else user)
    msg = str(err.value)
    assert NAME in msg and "corrupt or a different version" in msg and DATA_FILES[NAME] in msg
    assert ("BLOCKMOVER_DATA" if by_env else "--data-dir") in msg
    assert (user / NAME).read_bytes() == before  # the user's file is left alone


def test_unknown_name():
    with pytest.raises(DataError) as err:
        data_file("nope.json.gz")
    msg = str(err.value)
    assert "nope.json.gz" in msg
    for name in DATA_FILES:
        assert name in msg
