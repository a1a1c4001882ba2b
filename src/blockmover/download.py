"""Locate, download and verify the Bisk et al. (2016) blocks data files.

Where the data lives, in order of precedence:

1. an explicit folder (the ``--data-dir`` option, ``explicit`` argument here);
2. the folder named by the environment variable ``BLOCKMOVER_DATA``;
3. a per-user download cache, ``platformdirs.user_cache_dir("blockmover")/bisk2016``
   (the environment variable ``BLOCKMOVER_CACHE`` replaces ``user_cache_dir("blockmover")``,
   so the files then go in ``$BLOCKMOVER_CACHE/bisk2016``).

A folder the user named (1 or 2) is only read, never written: a missing or mismatching file is a
:class:`DataError`. The cache is filled on first use by downloading from :data:`BASE_URL`
(overridable with ``BLOCKMOVER_DATA_URL``). Every file is checked against the sha256 pinned in
:data:`DATA_FILES`; a download goes to a temporary file in the cache folder and is moved into place
with :func:`os.replace` only once verified, so the final name never holds a partial or unverified
file.
"""

from __future__ import annotations

import contextlib
import hashlib
import http.client
import os
import tempfile
import urllib.error
import urllib.request
from pathlib import Path
from typing import BinaryIO

import platformdirs

from blockmover.errors import DataError

__all__ = [
    "BASE_URL",
    "DATA_FILES",
    "DataError",
    "data_dir",
    "data_file",
    "file_url",
]

#: File name -> full sha256 of the published file.
DATA_FILES: dict[str, str] = {
    "trainset_blank.json.gz": "c6cb11712306d56e0eb05eae11e7be3aa46bb24532f07e5dc40cf9b79e21f6a9",
    "devset_blank.json.gz": "2c7ba54b5b5e01e371daeadeea084e7f48b75ff7f5ebce6c71505113f7051553",
    "testset_blank.json.gz": "85ef6b1453a8c49fc20ffc1cc494da3545aefbf314d9082b995b890a6d555443",
    "trainset.json.gz": "d6bbdb48f15c39bde26572338c668b80989b0e446a99b7f4539ef3dde3bd1242",
    "devset.json.gz": "10472c20b5e05cacc8c2b53d5126178746784c335baa15b894e469445d816799",
    "testset.json.gz": "631f3ba94092b61c02e45ef55b6590d1b9db32dfa2a6709ce4305e3c59b4a76a",
}

#: Canonical public source of the files; ``BLOCKMOVER_DATA_URL`` overrides it.
BASE_URL = "https://raw.githubusercontent.com/ybisk/GroundedLanguage/master/Data/"

ENV_DATA = "BLOCKMOVER_DATA"
ENV_CACHE = "BLOCKMOVER_CACHE"
ENV_URL = "BLOCKMOVER_DATA_URL"
CACHE_SUBDIR = "bisk2016"
TIMEOUT = 30.0  # seconds, per network operation
_CHUNK = 1 << 16
_TMP_SUFFIX = ".part"

# (resolved path, st_mtime_ns, st_size) -> sha256 hex digest, for files already hashed.
_verified: dict[tuple[str, int, int], str] = {}


class _SaveError(Exception):
    """Writing the temporary download file failed (wraps the OSError)."""


def _env(name: str) -> str | None:
    value = os.environ.get(name, "").strip()
    return value or None


def _cache_dir() -> Path:
    root = _env(ENV_CACHE)
    base = Path(root).expanduser() if root else Path(platformdirs.user_cache_dir("blockmover"))
    return base / CACHE_SUBDIR


def _base_url() -> str:
    url = _env(ENV_URL) or BASE_URL
    return url if url.endswith("/") else url + "/"


def file_url(name: str) -> str:
    """The URL ``name`` is downloaded from (honours ``BLOCKMOVER_DATA_URL``)."""
    return _base_url() + name


def data_dir(explicit: str | Path | None = None) -> tuple[Path, bool]:
    """Resolve the data folder: ``explicit``, else ``$BLOCKMOVER_DATA``, else the download cache.

    Returns the folder and whether it is the download cache (which :func:`data_file` may write
    to); a folder the user named is never written to.
    """
    if explicit is not None and str(explicit).strip():
        return Path(explicit).expanduser(), False
    env = _env(ENV_DATA)
    if env:
        return Path(env).expanduser(), False
    return _cache_dir(), True


def _sha256(path: Path) -> str:
    """sha256 of ``path``, remembered per (path, mtime, size) so repeat calls don't re-hash."""
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    digest = _verified.get(key)
    if digest is None:
        h = hashlib.sha256()
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(_CHUNK), b""):
                h.update(chunk)
        digest = h.hexdigest()
        _verified[key] = digest
    return digest


def _remember(path: Path, digest: str) -> None:
    st = path.stat()
    _verified[(str(path.resolve()), st.st_mtime_ns, st.st_size)] = digest


def _by_hand(name: str, cache: Path) -> str:
    return (
        f"To supply it by hand, download {file_url(name)} on a machine with internet access and "
        f"either put it in {cache}, or pass --data-dir DIR (or set {ENV_DATA}=DIR) to a folder "
        f"holding {name}."
    )


def data_file(
    name: str,
    explicit_dir: str | Path | None = None,
    *,
    download: bool = True,
    progress: bool = True,
) -> Path:
    """Return the path of data file ``name``, verified against its pinned sha256.

    In a folder the user named (``explicit_dir`` or ``$BLOCKMOVER_DATA``) the file must already
    exist. In the download cache a missing file is downloaded (unless ``download`` is false) and a
    corrupt one is deleted and downloaded again. ``progress`` shows a progress bar on stderr
    while downloading. Every failure is a :class:`DataError` with a message saying what to do.
    """
    if name not in DATA_FILES:
        known = ", ".join(sorted(DATA_FILES))
        raise DataError(f"Unknown data file {name!r}. The known data files are: {known}.")
    expected = DATA_FILES[name]
    folder, is_cache = data_dir(explicit_dir)
    path = folder / name

    if not is_cache:
        where = "--data-dir" if explicit_dir is not None else f"{ENV_DATA}"
        return _check_user_file(path, name, expected, where)

    if path.exists():
        try:
            ok = _sha256(path) == expected
        except OSError as e:
            raise DataError(
                f"Could not read the cached data file {path}: {e.strerror or e}. "
                f"Delete it (or fix its permissions) and run again. " + _by_hand(name, folder)
            ) from None
        if ok:
            return path
        _unlink(path)  # corrupt or a different version: drop it and fetch a fresh copy
        if not download:
            raise DataError(
                f"The cached copy of {name} in {folder} was corrupt and has been deleted; "
                f"downloading is turned off. Run again with downloading allowed. "
                + _by_hand(name, folder)
            )
    if not download:
        raise DataError(
            f"The data file {name} is not in the download cache {folder}, and downloading is "
            f"turned off. " + _by_hand(name, folder)
        )
    _download(name, folder, expected, progress)
    return path


def _check_user_file(path: Path, name: str, expected: str, where: str) -> Path:
    folder = path.parent
    fix = (
        f"Put a copy of {name} there (download {file_url(name)}), point {where} at a folder that "
        f"holds it, or drop --data-dir and unset {ENV_DATA} to have blockmover download it into "
        f"its cache ({_cache_dir()})."
    )
    if not folder.is_dir():
        raise DataError(f"The data folder {folder} (from {where}) does not exist. {fix}")
    if not path.is_file():
        raise DataError(f"The data file {name} is not in {folder} (from {where}). {fix}")
    try:
        got = _sha256(path)
    except OSError as e:
        raise DataError(f"Could not read the data file {path}: {e.strerror or e}. {fix}") from None
    if got != expected:
        raise DataError(
            f"The data file {path} is corrupt or a different version: its sha256 is {got}, "
            f"expected {expected}. Replace it with a fresh copy of {file_url(name)}, or drop "
            f"--data-dir and unset {ENV_DATA} to have blockmover download a verified copy into "
            f"its cache ({_cache_dir()})."
        )
    return path


def _unlink(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def _download(name: str, folder: Path, expected: str, progress: bool) -> None:
    url = file_url(name)
    path = folder / name
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=_TMP_SUFFIX, dir=folder)
    except OSError as e:
        raise DataError(
            f"Could not write to the download cache {folder}: {e.strerror or e}. Set "
            f"{ENV_CACHE} to a writable folder, or supply {name} yourself: "
            + _by_hand(name, folder)
        ) from None
    tmp = Path(tmp_name)
    done = False
    try:
        with os.fdopen(fd, "wb") as out:
            digest = _fetch(url, name, folder, out, progress)
            out.flush()
            os.fsync(out.fileno())
        if digest != expected:
            raise DataError(
                f"Downloaded {name} from {url}, but its sha256 is {digest}, expected {expected}: "
                f"the server sent a corrupt or different version of the file, and nothing was "
                f"saved. Try again later. " + _by_hand(name, folder)
            )
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
        done = True
        _remember(path, digest)
    except (OSError, _SaveError) as e:
        if isinstance(e, _SaveError):
            e = e.args[0]
        raise DataError(
            f"Could not save {name} into the download cache {folder}: {e.strerror or e}. Set "
            f"{ENV_CACHE} to a writable folder with free space. " + _by_hand(name, folder)
        ) from None
    finally:
        if not done:  # any failure, including KeyboardInterrupt: leave nothing behind
            _unlink(tmp)


def _fetch(url: str, name: str, folder: Path, out: BinaryIO, progress: bool) -> str:
    """Stream ``url`` into ``out``; return the sha256 of what was received."""

    def offline(reason: str) -> DataError:
        return DataError(
            f"Could not download the data file {name} from {url} ({reason}). This machine may be "
            f"offline, or the server unreachable. " + _by_hand(name, folder)
        )

    h = hashlib.sha256()
    try:
        with urllib.request.urlopen(url, timeout=TIMEOUT) as resp:
            headers = getattr(resp, "headers", None)
            length = headers.get("Content-Length") if headers is not None else None
            total = int(length) if length and length.isdigit() else None
            with _progress_bar(name, total, progress) as advance:
                while True:
                    chunk = resp.read(_CHUNK)
                    if not chunk:
                        break
                    h.update(chunk)
                    try:
                        out.write(chunk)
                    except OSError as e:
                        raise _SaveError(e) from e
                    advance(len(chunk))
    except urllib.error.HTTPError as e:
        raise offline(f"HTTP error {e.code} {e.reason}") from None
    except urllib.error.URLError as e:
        raise offline(f"{e.reason}") from None
    except TimeoutError:
        raise offline(f"no answer within {TIMEOUT:g} s") from None
    except (http.client.HTTPException, ConnectionError) as e:
        raise offline(f"connection failed: {e.__class__.__name__} {e}".strip()) from None
    except OSError as e:
        raise offline(f"{e.strerror or e}") from None
    except ValueError as e:
        raise DataError(
            f"Cannot download {name}: {url} is not a valid URL ({e}). Check {ENV_URL}. "
            + _by_hand(name, folder)
        ) from None
    return h.hexdigest()


@contextlib.contextmanager
def _progress_bar(name: str, total: int | None, show: bool):
    """Yield ``advance(n)``; draws a rich progress bar on stderr when ``show`` is true."""
    if not show:
        yield lambda n: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        DownloadColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
        TransferSpeedColumn,
    )

    bar = Progress(
        TextColumn("[bold]Downloading {task.description}"),
        BarColumn(),
        DownloadColumn(),
        TransferSpeedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    with bar:
        task = bar.add_task(name, total=total)
        yield lambda n: bar.advance(task, n)
