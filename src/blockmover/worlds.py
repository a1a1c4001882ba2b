"""Worlds: the one check every way in uses (the Python API, the CLI, the server), and reading
a world from a file (a plain JSON list of blocks, or state K of a scene file).

A world is 1 to `constants.MAX_BLOCKS` blocks, each exactly three finite JSON-style numbers
[x, y, z] in metres within `constants.WORLD_LIMITS`. Booleans and numeric strings are refused
rather than read as numbers, and a non-finite or huge value is an error, never turned into 0.0:
a model given such a world would answer with numbers that mean nothing.

This module sits low in the layers (constants only) so that the server's schema can use it
without importing torch.
"""

from __future__ import annotations

import gzip
import json
import math
import numbers
import zlib
from pathlib import Path

from blockmover.constants import MAX_BLOCKS, WORLD_LIMITS
from blockmover.errors import InputError

AXES = "xyz"


class WorldError(InputError):
    """A world that cannot be used; the message names the block and coordinate and says what is
    allowed. An InputError, so also a ValueError (callers of check_world catch that)."""


def _describe(value: object) -> str:
    """A short rendering of a user's value for a message (never the whole of a huge one)."""
    text = json.dumps(value) if isinstance(value, (bool, str)) or value is None else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value: object, where: str) -> float:
    """`value` as a finite float, or WorldError saying what it is instead."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        raise WorldError(f"{where} is {_describe(value)}, a boolean: give a number in metres")
    if isinstance(value, str):
        raise WorldError(
            f"{where} is the string {_describe(value)}: give a number in metres, without quotes"
        )
    if not isinstance(value, numbers.Real):
        kind = "null" if value is None else type(value).__name__
        raise WorldError(f"{where} is {kind}, not a number: give a number in metres")
    try:
        number = float(value)
    except (OverflowError, ValueError):  # an int too large for a float
        number = math.inf
    if not math.isfinite(number):
        raise WorldError(f"{where} is {_describe(value)}: give a finite number in metres")
    return number


def check_world(world: object, max_blocks: int = MAX_BLOCKS) -> list[list[float]]:
    """The world as a list of [x, y, z] floats, or WorldError naming what is wrong.

    Takes lists or tuples (or anything with `.tolist()`, e.g. a numpy array) of 1 to
    `max_blocks` blocks; each coordinate within `WORLD_LIMITS`.
    """
    if hasattr(world, "tolist") and not isinstance(world, (list, tuple)):
        world = world.tolist()
    if not isinstance(world, (list, tuple)):
        raise WorldError(
            f"a world is a list of blocks [x, y, z] (numbers, metres); got {type(world).__name__}"
        )
    if not world:
        raise WorldError(f"world is empty: give 1 to {max_blocks} blocks as [x, y, z]")
    if len(world) > max_blocks:
        raise WorldError(f"world has {len(world)} blocks; this model takes at most {max_blocks}")
    low_y, high_y = WORLD_LIMITS["y"]
    blocks = []
    for i, block in enumerate(world):
        if hasattr(block, "tolist") and not isinstance(block, (list, tuple)):
            block = block.tolist()
        if not isinstance(block, (list, tuple)):
            raise WorldError(
                f"block {i} is {_describe(block)}: expected 3 numbers [x, y, z] in metres"
            )
        if len(block) != 3:
            raise WorldError(f"block {i}: expected 3 numbers [x, y, z], got {len(block)}")
        x, y, z = (_number(v, f"block {i}, {axis}") for v, axis in zip(block, AXES, strict=True))
        for axis, value in (("x", x), ("z", z)):
            low, high = WORLD_LIMITS[axis]
            if not low <= value <= high:
                raise WorldError(
                    f"block {i}, {axis} = {value:g} is off the board "
                    f"(|{axis}| must be at most {high:g} m)"
                )
        if not low_y <= y <= high_y:
            raise WorldError(
                f"block {i}, y = {y:g} is out of range (height must be {low_y:g} to {high_y:g} m)"
            )
        blocks.append([x, y, z])
    return blocks


def _read_text(path: Path) -> str:
    try:
        opener = gzip.open if path.suffix == ".gz" else open
        with opener(path, "rt", encoding="utf-8") as handle:
            return handle.read()
    except (EOFError, zlib.error, gzip.BadGzipFile) as e:  # a truncated or damaged .gz
        raise WorldError(f"{path} is a damaged gzip file ({e}); fetch or write it again") from None
    except UnicodeDecodeError:
        raise WorldError(f"{path} is not UTF-8 text; a world file is JSON") from None
    except OSError as e:
        raise WorldError(f"cannot read {path}: {e.strerror or e}") from None


def _parse_json(text: str, path: Path, what: str) -> object:
    try:
        return json.loads(text)
    except RecursionError:
        raise WorldError(f"{path} is nested too deeply to be {what}") from None
    except json.JSONDecodeError as e:
        raise WorldError(f"{path} is not valid JSON ({e}); it should hold {what}") from None


def read_world(
    world: Path | None = None, scene: Path | None = None, state: int = 0
) -> list[list[float]]:
    """`--world FILE` (a list of [x, y, z], or {"world": [...]}) or `--scene FILE --state K`,
    checked by `check_world`; WorldError naming the file if unusable."""
    if (world is None) == (scene is None):
        raise WorldError("give exactly one of --world FILE or --scene FILE")
    given = world if world is not None else scene
    assert given is not None  # exactly one of the two was given
    path = Path(given)
    text = _read_text(path)
    if not text.strip():
        raise WorldError(f"{path} is empty; it should hold a list of blocks [x, y, z]")
    if world is not None:
        data = _parse_json(text, path, "a list of blocks [x, y, z]")
        blocks = data["world"] if isinstance(data, dict) and "world" in data else data
        where = f"{path}"
    else:
        first = _parse_json(text.splitlines()[0], path, "a scene (one JSON object a line)")
        states = first.get("states") if isinstance(first, dict) else None
        if not isinstance(states, list) or not states:
            raise WorldError(
                f"{path} is not a scene file (its first line has no list of 'states'); "
                "pass a plain world with --world"
            )
        if not 0 <= state < len(states):
            raise WorldError(
                f"{path} has states 0 to {len(states) - 1}; --state {state} is not one of them"
            )
        blocks = states[state]
        where = f"{path}, state {state}"
    try:
        return check_world(blocks)
    except WorldError as e:
        raise WorldError(f"{where}: {e}") from None
