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
