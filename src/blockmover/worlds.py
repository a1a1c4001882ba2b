"""Worlds from files: a plain JSON list of blocks, or state K of a scene file."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

from blockmover.errors import InputError


def read_world(
    world: Path | None = None, scene: Path | None = None, state: int = 0
) -> list[list[float]]:
    """`--world FILE` (a list of [x, y, z]) or `--scene FILE --state K`; InputError if unusable."""
    if (world is None) == (scene is None):
        raise InputError("give exactly one of --world FILE or --scene FILE")
    path = world if world is not None else scene
    assert path is not None  # exactly one of the two was given
    try:
        opener = gzip.open if path.suffix == ".gz" else open
        with opener(path, "rt", encoding="utf-8") as handle:
            text = handle.read()
    except OSError as e:
        raise InputError(f"cannot read {path}: {e.strerror or e}") from None
    try:
        if world is not None:
            data = json.loads(text)
            return data["world"] if isinstance(data, dict) and "world" in data else data
        first = json.loads(text.splitlines()[0]) if text.strip() else {}
    except json.JSONDecodeError as e:
        raise InputError(f"{path} is not valid JSON: {e}") from None
    states = first.get("states") if isinstance(first, dict) else None
    if not states:
        raise InputError(
            f"{path} is not a scene file (no 'states'); pass a plain world with --world"
        )
    if not 0 <= state < len(states):
        raise InputError(
            f"{path} has states 0 to {len(states) - 1}; --state {state} is not one of them"
        )
    return states[state]
