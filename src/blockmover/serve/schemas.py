"""The demo server's request and answer bodies, validated by pydantic.

Non-finite numbers are refused both ways (``allow_inf_nan=False``): a request with one is a 422, a
predictor answer with one is not sent (the app answers 503).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from blockmover.constants import MAX_BLOCKS, WORLD_LIMITS

MAX_INSTRUCTION_CHARS = 1000

Coordinate = Annotated[float, Field(allow_inf_nan=False)]
Block = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
"""One block's centre [x, y, z] in metres."""


def check_world(world: list[list[float]], max_blocks: int = MAX_BLOCKS) -> list[list[float]]:
    """The block count and each block's position within `constants.WORLD_LIMITS`."""
    if not world:
        raise ValueError(f"world is empty: give 1 to {max_blocks} blocks as [x, y, z]")
    if len(world) > max_blocks:
        raise ValueError(f"world has {len(world)} blocks; this model takes at most {max_blocks}")
    low_y, high_y = WORLD_LIMITS["y"]
    for i, (x, y, z) in enumerate(world):
        for name, value in (("x", x), ("z", z)):
            if abs(value) > WORLD_LIMITS[name]:
                raise ValueError(
                    f"block {i}: {name} = {value:g} is off the board "
                    f"(|{name}| must be at most {WORLD_LIMITS[name]:g} m)"
                )
        if not low_y <= y <= high_y:
            raise ValueError(
                f"block {i}: y = {y:g} is out of range (height must be {low_y:g} to {high_y:g} m)"
            )
    return world


def _check_instruction(instruction: str) -> str:
    instruction = instruction.strip()
    if not instruction:
        raise ValueError("instruction is empty: type what to do, e.g. 'move the top block left'")
    if len(instruction) > MAX_INSTRUCTION_CHARS:
        raise ValueError(
            f"instruction is too long ({len(instruction)} characters; "
            f"at most {MAX_INSTRUCTION_CHARS})"
        )
    return instruction


class PredictRequest(BaseModel):
    """Body of ``POST /api/predict``: numbers must be JSON numbers, text a JSON string."""

    model_config = ConfigDict(strict=True, extra="ignore", allow_inf_nan=False)

    world: Annotated[list[Block], AfterValidator(check_world)]
    instruction: Annotated[str, AfterValidator(_check_instruction)]


class PredictResponse(BaseModel):
    """Answer of ``POST /api/predict``: DESIGN.md's prediction fields, any extra fields the
    predictor gives, and the time the prediction took."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    source: int
    source_probs: list[Coordinate]
    reference: int
    reference_probs: list[Coordinate]
    offset: Block
    target: Block
    unknown_words: list[str] = []
    elapsed_ms: Coordinate


_COORDS = "xyz"


def describe_errors(errors: Sequence[Mapping[str, Any]]) -> str:
    """Pydantic errors as one line a person can act on, e.g. 'block 3, y: ...'."""
    parts = []
    for err in errors[:3]:
        loc = [p for p in err.get("loc", ()) if p not in ("body", "path", "query")]
        kind, msg = err.get("type"), str(err.get("msg", "invalid value"))
        msg = msg.removeprefix("Value error, ")
        if not loc and kind in ("model_type", "model_attributes_type", "dict_type"):
            parts.append('send a JSON object {"world": [[x, y, z], ...], "instruction": "..."}')
        elif len(loc) >= 2 and loc[0] == "world" and isinstance(loc[1], int):
            where = f"block {loc[1]}"
            if kind in ("too_short", "too_long"):
                got = err.get("ctx", {}).get("actual_length", "?")
                msg = f"expected 3 numbers [x, y, z], got {got}"
            elif len(loc) >= 3 and isinstance(loc[2], int) and 0 <= loc[2] < 3:
                where += f", {_COORDS[loc[2]]}"
            parts.append(f"{where}: {msg}")
        elif loc and kind == "value_error":
            parts.append(msg)  # our own messages already name the field
        else:
            parts.append(f"{'.'.join(str(p) for p in loc)}: {msg}" if loc else msg)
    if len(errors) > 3:
        parts.append(f"and {len(errors) - 3} more")
    return "; ".join(parts)
