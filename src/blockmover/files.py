"""Writing a file a user will read: whole or not at all, and a refusal as one clear error.

Every file blockmover writes (run-folder files, predictions, pictures, tables, sweep results,
the shipped weights) goes through `write_file`: the bytes go to a temporary file in the same
folder, are synced to the disk, and the temporary file is renamed over the final name. A rename
within one folder is atomic, so a reader sees the old file or the whole new one, never a part;
a full disk, a read-only mount or a refused permission leaves what was there before as it was,
and the temporary file is removed. A writer killed between the two (-9, or Ray cancelling its
task) leaves the temporary file beside an intact final one; the run folder's next lock holder
removes it (`remove_temporaries`). A symlink at the final name is replaced, never written
through, and the new file gets the mode of any new file (0666 less the umask, 0644 usually).

The bytes are written with `os.write`, so the one place a disk can refuse them is here, and an
OSError becomes a WriteError naming the path and the cause in plain words.

`-` as the path of a text output (`write_output`) means standard output.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import sys
from pathlib import Path

from blockmover.errors import WriteError

STDOUT = "-"

# The causes a user can act on, in plain words; any other errno keeps the system's wording.
CAUSES = {
    errno.ENOSPC: "no space left on the disk",
    errno.EDQUOT: "the disk quota is used up",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.EISDIR: "a folder is there where a file was expected",
    errno.ENOTDIR: "part of the path is a file where a folder was expected",
    errno.EEXIST: "a file is there where a folder was expected",
    errno.ENAMETOOLONG: "the name is too long for the file system",
    errno.EFBIG: "the file is too large for the file system",
    errno.ENOENT: "its folder does not exist",
    errno.EIO: "the disk reported an input/output error",
}


def plain_cause(err: OSError) -> str:
    """What went wrong, in words a user can act on."""
    if err.errno in CAUSES:
        return CAUSES[err.errno]
    return (err.strerror or str(err) or type(err).__name__).lower()


def write_error(path: Path, err: OSError) -> WriteError:
    return WriteError(path, plain_cause(err), err.errno)


TEMPORARY = re.compile(r"\..+\.[0-9a-f]{12}\.tmp")  # the names `_temporary` gives


def _temporary(path: Path) -> Path:
    # The final name shortened: the temporary one must fit where the final one fits.
    return path.parent / f".{path.name[:200]}.{secrets.token_hex(6)}.tmp"


def remove_temporaries(folder: str | Path, spare: tuple[str, ...] = ()) -> None:
    """Delete the temporary files `write_file` left in `folder` when its writer was killed
    (-9, or Ray cancelling a task) between creating one and renaming it into place. The final
    files are whole either way: this only tidies. Call it only while holding the folder's
    writer lock, so that no live write's temporary is taken; the temporaries of files whose
    names start with one of `spare` are kept (files that others write without that lock)."""
    with contextlib.suppress(OSError):
        for entry in os.scandir(folder):
            if (
                TEMPORARY.fullmatch(entry.name)
                and not entry.name[1:].startswith(spare)
                and entry.is_file(follow_symlinks=False)
            ):
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)


def make_folder(folder: str | Path, for_path: str | Path | None = None) -> Path:
    """`mkdir -p folder`, or WriteError naming `for_path` (default: the folder) and why."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise write_error(Path(for_path or folder), err) from None
    return folder


def write_file(path: str | Path, data: bytes | str) -> Path:
    """Write `data` (text is UTF-8) to `path` atomically and durably; WriteError if the disk
    refuses it, with the old file, if any, left untouched. Makes missing parent folders."""
    path = Path(path)
    blob = data.encode("utf-8") if isinstance(data, str) else data
    make_folder(path.parent, path)
    tmp = _temporary(path)
    fd = -1
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        view = memoryview(blob)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)  # the bytes are on the disk before the name points at them
        os.close(fd)
        fd = -1
        os.replace(tmp, path)
    except OSError as err:
        raise write_error(path, err) from None
    finally:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)  # gone already once renamed
    _sync_folder(path.parent)
    return path


def _sync_folder(folder: Path) -> None:
    """Make the rename itself durable; a file system that cannot sync a folder is no error."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def is_stdout(path: str | Path | None) -> bool:
    return path is not None and str(path) == STDOUT


def write_output(path: str | Path, text: str) -> None:
    """A text output (JSON lines): to `path` as `write_file`, or to standard output for `-`.
    A reader that closes the pipe early raises BrokenPipeError (the CLI ends quietly)."""
    if is_stdout(path):
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        write_file(path, text)
