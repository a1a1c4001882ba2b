"""The package's one exception family: every error a user can fix derives from BlockmoverError.

The CLI prints a BlockmoverError as one line `error: ...` and exits with code 2; anything else
is a bug and keeps its traceback. Errors that used to be ValueErrors still are (a second base),
so `except ValueError` in callers keeps working.
"""

from __future__ import annotations


class BlockmoverError(Exception):
    """A problem the user can fix; the message names the file, config key or value, and what to do."""


class ConfigError(BlockmoverError, ValueError):
    """A config name, file, key or value that cannot be used."""


class DataError(BlockmoverError):
    """A data file is missing, corrupt or cannot be fetched."""


class CheckpointError(BlockmoverError):
    """A weights or state file of a run folder that cannot be read."""


class RunError(BlockmoverError, ValueError):
    """A run folder that cannot be used."""


class TrainingError(BlockmoverError, RuntimeError):
    """A run that cannot go on (non-finite loss, a folder holding another config)."""


class InputError(BlockmoverError, ValueError):
    """A world, instruction, option or argument that cannot be used as given."""


class WriteError(BlockmoverError):
    """A file the disk refused (full, read-only, permission, a folder in the way): `path`,
    `cause` (in plain words) and `code` (the errno) say which and why, `advice` what to do."""

    def __init__(self, path: object, cause: str, code: int | None = None, advice: str = "") -> None:
        super().__init__(f"cannot write {path}: {cause}" + (f"; {advice}" if advice else ""))
        self.path, self.cause, self.code, self.advice = path, cause, code, advice

    def __reduce__(self) -> tuple[type, tuple[object, str, int | None, str]]:
        return WriteError, (self.path, self.cause, self.code, self.advice)  # whole through Ray


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a command; everything that stops on Ctrl-C stops on it.
    `note` says what finished and how to resume (the CLI prints it and exits 128 + signum;
    a signum of None is the signal the command received, as a bare KeyboardInterrupt is)."""

    def __init__(self, signum: int | None, note: str = "") -> None:
        super().__init__(signum, note)
        self.signum, self.note = signum, note
