"""The demo server's request and answer bodies, validated by pydantic.

The request's world goes through `blockmover.worlds.check_world`, the one world check the Python
API and the CLI use too; its JSON schema states the same limits (1 to MAX_BLOCKS blocks of three
numbers within `WORLD_LIMITS`), so that the published OpenAPI schema says exactly what the server
accepts. Non-finite numbers are refused both ways: a request with one is a 422, a predictor answer
with one is not sent (the app answers 503).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PlainValidator, WithJsonSchema

from blockmover.constants import MAX_BLOCKS, WORLD_LIMITS
from blockmover.worlds import MAX_LABEL_CHARS, check_world

MAX_INSTRUCTION_CHARS = 1000

Coordinate = Annotated[float, Field(allow_inf_nan=False)]
Block = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
"""One block's centre [x, y, z] in metres."""


def _axis_schema(axis: str) -> dict[str, Any]:
    low, high = WORLD_LIMITS[axis]
    return {"type": "number", "minimum": low, "maximum": high, "title": axis}


WORLD_SCHEMA: dict[str, Any] = {
    "type": "array",
    "description": "1 to MAX_BLOCKS blocks [x, y, z], metres: |x|, |z| <= 3, 0 <= y <= 3.",
    "minItems": 1,
    "maxItems": MAX_BLOCKS,
    "items": {
        "type": "array",
        "prefixItems": [_axis_schema(axis) for axis in "xyz"],
        "items": False,
        "minItems": 3,
        "maxItems": 3,
    },
}

World = Annotated[
    list[list[float]],
    PlainValidator(lambda value: check_world(value)),  # a lambda: pydantic would pass `info`
    WithJsonSchema(WORLD_SCHEMA),
]
"""The request's world: validated by `check_world`, described by `WORLD_SCHEMA`."""

# Exactly the characters str.strip() removes, spelled out so that every regex engine (Python's,
# a schema fuzzer's, a JavaScript client's) reads the pattern alike; ECMA's \s differs.
_SPACE = "".join(f"\\u{c:04x}" for c in range(0x10000) if chr(c).isspace())
INSTRUCTION_SCHEMA: dict[str, Any] = {
    "type": "string",
    "description": "Free text: not blank, at most MAX_INSTRUCTION_CHARS characters once leading "
    "and trailing whitespace is removed, valid Unicode (no lone surrogates).",
    "pattern": (
        f"^[{_SPACE}]*[^{_SPACE}]"
        f"(?:[\\s\\S]{{0,{MAX_INSTRUCTION_CHARS - 2}}}[^{_SPACE}])?[{_SPACE}]*$"
    ),
}


def _no_surrogates(text: str, what: str) -> str:
    for i, char in enumerate(text):
        if "\ud800" <= char <= "\udfff":
            raise ValueError(
                f"{what} holds a lone surrogate (U+{ord(char):04X}) at character {i}, "
                "which is not text: send valid Unicode (a character outside the basic plane is "
                "one JSON escape pair, e.g. \\ud83d\\ude00)"
            )
    return text


LABEL_SCHEMA: dict[str, Any] = {
    "type": "string",
    "description": "A block's label (a digit or logo): not blank, at most MAX_LABEL_CHARS "
    "characters, valid Unicode.",
    "minLength": 1,
    "maxLength": MAX_LABEL_CHARS,
    "pattern": f"[^{_SPACE}]",
}
Label = Annotated[
    str,
    AfterValidator(lambda text: _no_surrogates(text, "a label")),
    WithJsonSchema(LABEL_SCHEMA),
]


def _check_instruction(instruction: str) -> str:
    instruction = _no_surrogates(instruction, "instruction").strip()
    if not instruction:
        raise ValueError("instruction is empty: type what to do, e.g. 'move the top block left'")
    if len(instruction) > MAX_INSTRUCTION_CHARS:
        raise ValueError(
            f"instruction is too long ({len(instruction)} characters; "
            f"at most {MAX_INSTRUCTION_CHARS})"
        )
    return instruction


Readout = Literal["expectation", "most-probable", "grid"]
"""How the target is read (`blockmover.predict.READOUTS`): E[R] + mu_o, the most probable
reference + mu_o, or E[R] + mu_o snapped to the labeled data's lattice."""
Reading = Literal["none", "every", "sides", "mixed"]
"""How the world was read (`api.Result.mirror_average`): as given, or also mirrored left to
right and the readings averaged (`model.mirror_average`); `mixed` for an ensemble of both."""


class PredictRequest(BaseModel):
    """Body of ``POST /api/predict``: numbers must be JSON numbers, text a JSON string.
    ``readout`` is optional: null or absent means the server's (``serve --readout``, else the
    run's own)."""

    model_config = ConfigDict(strict=True, extra="ignore", allow_inf_nan=False)

    world: World
    instruction: Annotated[
        str, AfterValidator(_check_instruction), WithJsonSchema(INSTRUCTION_SCHEMA)
    ]
    labels: Annotated[
        list[Label] | None,
        Field(
            max_length=MAX_BLOCKS,
            description='Optional: one label per block (a digit or logo, e.g. "heineken"), '
            "as the labeled data's blocks carry; omitted or null for blank blocks.",
        ),
    ] = None
    readout: Readout | None = None


class PredictResponse(BaseModel):
    """Answer of ``POST /api/predict``: docs/design.md's prediction fields, the placed target
    (the nearest pose a block can occupy; null only from a predictor that does not place), any
    extra fields the predictor gives, and the time the prediction took."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    source: int
    source_probs: list[Coordinate]
    reference: int
    reference_probs: list[Coordinate]
    offset: Block
    target: Block
    placed_target: Block | None = None
    readout: Readout | None = None  # the read-out the target was read by
    mirror_average: Reading | None = None  # how the world was read (`serve --mirror-average`)
    unknown_words: list[str] = []
    elapsed_ms: Coordinate


class ErrorResponse(BaseModel):
    """Every error answer: one readable line."""

    error: str


def describe_errors(errors: Sequence[Mapping[str, Any]]) -> str:
    """Pydantic errors as one line a person can act on, e.g. 'world: block 3, y = ...'."""
    parts = []
    for err in errors[:3]:
        loc = [p for p in err.get("loc", ()) if p not in ("body", "path", "query")]
        kind, msg = err.get("type"), str(err.get("msg", "invalid value"))
        msg = msg.removeprefix("Value error, ")
        if not loc and kind in ("model_type", "model_attributes_type", "dict_type"):
            parts.append('send a JSON object {"world": [[x, y, z], ...], "instruction": "..."}')
        elif loc and kind == "value_error":
            parts.append(msg)  # our own messages (the world check's, the instruction's) name it
        else:
            parts.append(f"{'.'.join(str(p) for p in loc)}: {msg}" if loc else msg)
    if len(errors) > 3:
        parts.append(f"and {len(errors) - 3} more")
    return "; ".join(parts)
