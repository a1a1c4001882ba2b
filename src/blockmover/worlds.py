"""Worlds: the one check every way in uses (the Python API, the CLI, the server), and reading
a world from a file (a plain JSON list of blocks, `{"blocks": [...], "labels": [...]}`, or state
K of a scene file).

A world is 1 to `constants.MAX_BLOCKS` blocks, each exactly three finite JSON-style numbers
[x, y, z] in metres within `constants.WORLD_LIMITS`. Booleans and numeric strings are refused
rather than read as numbers, and a non-finite or huge value is an error, never turned into 0.0:
a model given such a world would answer with numbers that mean nothing. A world may carry labels
(the digits and logos of the labeled data): one non-empty string of at most `MAX_LABEL_CHARS`
characters per block (`check_labels`), or none for blank blocks.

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
MAX_LABEL_CHARS = 40
"""The longest block label taken ("mercedes benz" is 13)."""

LOGOS = (
    "adidas",
    "bmw",
    "burger king",
    "coca cola",
    "esso",
    "heineken",
    "hp",
    "mcdonalds",
    "mercedes benz",
    "nvidia",
    "pepsi",
    "shell",
    "sri",
    "starbucks",
    "stella artois",
    "target",
    "texaco",
    "toyota",
    "twitter",
    "ups",
)
"""The logo blocks' labels, in the order of the blocks (alphabetical, as the release's images)."""


def block_labels(decoration: str | None, blocks: int) -> tuple[str, ...] | None:
    """The label of each block of a world of the labeled data: block i carries the i-th digit
    (`1`..`20`) or logo (`LOGOS`), in worlds of fewer than 20 blocks too (the first label a
    sentence names is the moved block in 93-96% of the A0 sentences either way); None for blank
    blocks."""
    if decoration == "digit":
        return tuple(str(i + 1) for i in range(blocks))
    if decoration == "logo":
        return LOGOS[:blocks]
    return None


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


def check_labels(labels: object, blocks: int) -> list[str] | None:
    """The labels as a list of stripped strings, one per block, or None for blank blocks; a
    WorldError saying what is wrong otherwise (a count that is not the world's, an empty or
    over-long label, a label that is not a string)."""
    if labels is None:
        return None
    if not isinstance(labels, (list, tuple)):
        raise WorldError(
            f"labels are a list of strings, one per block; got {type(labels).__name__}"
        )
    if len(labels) != blocks:
        raise WorldError(
            f"{len(labels)} labels for {blocks} blocks: give one label per block, or none"
        )
    checked = []
    for i, label in enumerate(labels):
        if not isinstance(label, str):
            raise WorldError(f'label {i} is {_describe(label)}: a label is a string, e.g. "7"')
        text = label.strip()
        if not text:
            raise WorldError(f'label {i} is empty: name the block (e.g. "heineken" or "7")')
        if len(text) > MAX_LABEL_CHARS:
            raise WorldError(
                f"label {i} is {len(text)} characters long; a label has at most {MAX_LABEL_CHARS}"
            )
        checked.append(text)
    return checked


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
    """`--world FILE` or `--scene FILE --state K`, its blocks only (`read_labeled_world`)."""
    return read_labeled_world(world, scene, state)[0]


def read_labeled_world(
    world: Path | None = None, scene: Path | None = None, state: int = 0
) -> tuple[list[list[float]], list[str] | None]:
    """`--world FILE` (a list of [x, y, z], or {"blocks" or "world": [...], "labels": [...]})
    or `--scene FILE --state K` (labeled when the scene has a `decoration`), checked by
    `check_world` and `check_labels`; WorldError naming the file if unusable."""
    if (world is None) == (scene is None):
        raise WorldError("give exactly one of --world FILE or --scene FILE")
    given = world if world is not None else scene
    assert given is not None  # exactly one of the two was given
    path = Path(given)
    text = _read_text(path)
    if not text.strip():
        raise WorldError(f"{path} is empty; it should hold a list of blocks [x, y, z]")
    labels: object = None
    if world is not None:
        data = _parse_json(text, path, "a list of blocks [x, y, z]")
        blocks = data
        if isinstance(data, dict):
            blocks = data.get("blocks", data.get("world"))
            if blocks is None:
                raise WorldError(
                    f'{path} holds an object without "blocks": give {{"blocks": [[x, y, z], '
                    '...], "labels": [...]} or a plain list of blocks'
                )
            labels = data.get("labels")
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
        if isinstance(blocks, list) and isinstance(first, dict):
            labels = block_labels(first.get("decoration"), len(blocks))
        where = f"{path}, state {state}"
    try:
        checked = check_world(blocks)
        return checked, check_labels(labels, len(checked))
    except WorldError as e:
        raise WorldError(f"{where}: {e}") from None
