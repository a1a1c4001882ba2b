"""The grammar of templated instructions: descriptors of a block, relations, templates.

A templated instruction asks one thing plainly ("move the leftmost block to the right of the
block nearest the centre") in a real world, and its answer is computed from the blocks'
positions alone. The probe files (`blockmover.probes`) and the templated training sentences of
`best` (`blockmover.augment.synthetic_examples`) are both drawn from it.

Axes as in the data: "left"/"right" is -x/+x, "top"/"bottom" of the board is +z/-z, "on top of" is
one level up (+y). A descriptor is used only where its block is unambiguous: the winner beats the
runner-up by at least `MARGIN` block lengths.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from blockmover.config import SyntheticGrammar
from blockmover.constants import BLOCK_LENGTH, BOARD_HALF_EXTENT

MARGIN = 0.75  # block lengths between the described block and the next candidate


@dataclass(frozen=True)
class Probe:
    """One templated instruction in a world (metres); `source` and `target` are its answers."""

    split: str
    scene: str
    start: int
    kind: str
    instruction: str
    world: list[list[float]]
    source: int
    target: list[float]


def _clear(world: np.ndarray) -> np.ndarray:
    """(N,) bool: nothing stands on the block."""
    plane = np.linalg.norm(world[:, None, [0, 2]] - world[None, :, [0, 2]], axis=-1)  # (N, N)
    above = (plane < BLOCK_LENGTH / 2) & (world[None, :, 1] > world[:, None, 1] + BLOCK_LENGTH / 2)
    return ~above.any(axis=1)


def _extreme(values: np.ndarray, candidates: np.ndarray, largest: bool) -> int | None:
    """Index of the clear winner of `values` among `candidates` (bool), or None."""
    idx = np.flatnonzero(candidates)
    if len(idx) < 2:
        return None
    order = idx[np.argsort(-values[idx] if largest else values[idx], kind="stable")]
    gap = abs(values[order[0]] - values[order[1]]) / BLOCK_LENGTH
    return int(order[0]) if gap >= MARGIN else None


def _ranked(values: np.ndarray, candidates: np.ndarray, largest: bool, rank: int) -> int | None:
    """Index of the `rank`-th (0 = first) of `values` among `candidates`, when it is clearly apart
    from its neighbours in that order, or None."""
    idx = np.flatnonzero(candidates)
    if len(idx) < rank + 2:
        return None
    order = idx[np.argsort(-values[idx] if largest else values[idx], kind="stable")]
    gaps = np.abs(np.diff(values[order])) / BLOCK_LENGTH  # between consecutive blocks
    if gaps[rank] < MARGIN or (rank > 0 and gaps[rank - 1] < MARGIN):
        return None
    return int(order[rank])


# Descriptors: name -> (phrasings, function(world, candidates) -> index or None). Only blocks on
# the table with nothing on them are described, so "the leftmost block" never means half a tower.
# "top"/"bottom" are the board's (+z/-z), as the crowd uses them.
def _axis(axis: int, largest: bool, rank: int = 0):
    return lambda w, c: _ranked(w[:, axis], c, largest, rank)


def _centre(w: np.ndarray, c: np.ndarray) -> int | None:
    return _ranked(np.linalg.norm(w[:, [0, 2]], axis=1), c, largest=False, rank=0)


DESCRIPTORS = {
    "leftmost": (
        ("the leftmost block", "the block furthest to the left", "the block on the far left"),
        _axis(0, False),
    ),
    "rightmost": (
        ("the rightmost block", "the block furthest to the right", "the block on the far right"),
        _axis(0, True),
    ),
    "topmost": (
        ("the block closest to the top", "the topmost block", "the block nearest the top edge"),
        _axis(2, True),
    ),
    "bottommost": (
        (
            "the block closest to the bottom",
            "the bottommost block",
            "the block nearest the bottom edge",
        ),
        _axis(2, False),
    ),
    "centre": (
        (
            "the block nearest the centre",
            "the block closest to the middle",
            "the most central block",
        ),
        _centre,
    ),
    "second-left": (
        ("the second block from the left", "the second leftmost block"),
        _axis(0, False, 1),
    ),
    "second-right": (
        ("the second block from the right", "the second rightmost block"),
        _axis(0, True, 1),
    ),
    "second-top": (("the second block from the top",), _axis(2, True, 1)),
    "second-bottom": (("the second block from the bottom",), _axis(2, False, 1)),
}
RELATIONS = {  # phrasings, offset from the reference in block lengths
    "left": (("to the left of", "left of", "directly to the left of"), np.array([-1.0, 0.0, 0.0])),
    "right": (
        ("to the right of", "right of", "directly to the right of"),
        np.array([1.0, 0.0, 0.0]),
    ),
    "on": (("on top of", "onto", "on"), np.array([0.0, 1.0, 0.0])),
}
TEMPLATES = (
    "move {s} {r} {t}",
    "put {s} {r} {t}",
    "place {s} {r} {t}",
    "take {s} and put it {r} {t}",
)


def _rows(world: np.ndarray) -> list[np.ndarray] | None:
    """The table-level blocks grouped into rows along z, from the top of the board (+z) down:
    (N,) bool masks. Consecutive blocks (in z) more than `MARGIN` apart start a new row; a gap
    between a third of a block and `MARGIN` leaves membership unclear, and the world gets None."""
    on_table = np.flatnonzero(world[:, 1] < BLOCK_LENGTH)
    if len(on_table) < 2:
        return None
    order = on_table[np.argsort(-world[on_table, 2], kind="stable")]
    gaps = -np.diff(world[order, 2]) / BLOCK_LENGTH  # (n - 1,) >= 0
    if ((gaps > 1 / 3) & (gaps < MARGIN)).any():
        return None
    row_of = np.r_[0, np.cumsum(gaps >= MARGIN)]  # (n,) row number, 0 = the top row
    rows = []
    for r in range(row_of[-1] + 1):
        mask = np.zeros(len(world), dtype=bool)
        mask[order[row_of == r]] = True
        rows.append(mask)
    return rows


def _in_row(row: int, from_top: bool, largest_x: bool):
    """The leftmost (or rightmost) clear block of a row counted from the top (or bottom)."""

    def describe(w: np.ndarray, c: np.ndarray) -> int | None:
        rows = _rows(w)
        if rows is None or len(rows) < 2 or row >= len(rows):
            return None
        mask = rows[row] if from_top else rows[-1 - row]
        return _ranked(w[:, 0], c & mask, largest_x, rank=0)

    return describe


@dataclass(frozen=True)
class Grammar:
    """What templated instructions are made of: descriptors (name -> (phrasings, function(world,
    candidates) -> index or None)), relations (name -> (phrasings, offset from the reference in
    block lengths)) and templates with {s}, {r} and {t} slots.

    A `careful` grammar reads as a careful reader would (`CAREFUL`): a description holds for
    every clear block, the tops of stacks too, not only for the blocks on the table; a block may
    also be described through its neighbour (`neighbours`: name -> (phrasings, offset in block
    lengths), "the block just right of the leftmost block"); a descriptor may be phrased
    otherwise where it names the reference (`references`: "on top of the tallest stack"); a
    target beside a block stands on the table; and a move moves its block."""

    descriptors: dict
    relations: dict
    templates: tuple[str, ...]
    careful: bool = False
    neighbours: dict = field(default_factory=dict)
    references: dict = field(default_factory=dict)
    on_board: bool = False  # a target off the board (`BOARD_HALF_EXTENT`, its centre) is no cell


def _more(table: dict, extra: dict, distinct: bool = False) -> dict:
    """`table` with each entry's phrasings extended by `extra[name]` (a tuple of phrasings) or,
    for a name not in `table`, `extra[name]` (a whole entry) added; `distinct` drops an entry's
    repeated phrasings (the first kept)."""
    merged = {name: (phrases + extra.get(name, ()), fn) for name, (phrases, fn) in table.items()}
    if distinct:
        merged = {name: (tuple(dict.fromkeys(p)), fn) for name, (p, fn) in merged.items()}
    merged.update({name: entry for name, entry in extra.items() if name not in table})
    return merged


_ROWS = {  # the leftmost / rightmost block of the top, bottom and second rows
    f"{side}-{row_name}": (
        tuple(
            phrase.format(side=side, row=row_phrase)
            for phrase in ("the {side}most block in {row}", "the {side}most block of {row}")
            for row_phrase in row_phrases
        ),
        _in_row(rank, from_top, side == "right"),
    )
    for side in ("left", "right")
    for row_name, row_phrases, rank, from_top in (
        ("top-row", ("the top row", "the first row from the top"), 0, True),
        ("bottom-row", ("the bottom row", "the first row from the bottom"), 0, False),
        ("second-top-row", ("the second row from the top", "the second row"), 1, True),
        ("second-bottom-row", ("the second row from the bottom",), 1, False),
    )
}
EXTENDED = Grammar(
    descriptors=_more(
        DESCRIPTORS,
        {
            "leftmost": ("the far left block", "the left-most block", "the block farthest left"),
            "rightmost": (
                "the far right block",
                "the right-most block",
                "the block farthest right",
            ),
            "topmost": ("the block nearest the top", "the block furthest towards the top"),
            "bottommost": (
                "the block nearest the bottom",
                "the block furthest towards the bottom",
            ),
            "centre": (
                "the block nearest the center",
                "the block closest to the center",
                "the center block",
                "the middle block",
                "the block in the middle",
            ),
            "second-left": ("the 2nd block from the left",),
            "second-right": ("the 2nd block from the right",),
            "second-top": ("the 2nd block from the top", "the second topmost block"),
            "second-bottom": ("the 2nd block from the bottom", "the second bottommost block"),
            "third-left": (
                ("the third block from the left", "the third leftmost block"),
                _axis(0, False, 2),
            ),
            "third-right": (
                ("the third block from the right", "the third rightmost block"),
                _axis(0, True, 2),
            ),
            "third-top": (("the third block from the top",), _axis(2, True, 2)),
            "third-bottom": (("the third block from the bottom",), _axis(2, False, 2)),
            **_ROWS,
        },
    ),
    # "above" / "below" are the board's +z / -z, as in the data: of the train moves whose target
    # is one block from a block along z only, "above" is +z 38 times and -z 5, "below" -z 30 and
    # +z 5 (docs/deviations.md).
    relations=_more(
        RELATIONS,
        {
            "left": ("just left of", "immediately to the left of"),
            "right": ("just right of", "immediately to the right of"),
            "on": ("atop", "on top of", "stacked on"),
            "above": (("above", "just above", "directly above"), np.array([0.0, 0.0, 1.0])),
            "below": (("below", "just below", "directly below"), np.array([0.0, 0.0, -1.0])),
        },
    ),
    templates=TEMPLATES
    + (
        "pick up {s} and place it {r} {t}",
        "grab {s} and set it {r} {t}",
        "slide {s} {r} {t}",
        "move {s} so that it is {r} {t}",
        "{s} goes {r} {t}",
    ),
)


def _corner(right: bool, top: bool):
    """The block nearest a corner of the board: the largest of (+-x +- z) / sqrt 2."""
    sign = np.array([1.0 if right else -1.0, 1.0 if top else -1.0]) / np.sqrt(2)

    def describe(w: np.ndarray, c: np.ndarray) -> int | None:
        return _ranked(w[:, [0, 2]] @ sign, c, largest=True, rank=0)

    return describe


def _tallest(w: np.ndarray, c: np.ndarray) -> int | None:
    """The top block of the tallest stack: the highest clear block, a level above every other
    clear block, and itself on another block."""
    top = _ranked(w[:, 1], c, largest=True, rank=0)
    return top if top is not None and w[top, 1] - w[:, 1].min() > BLOCK_LENGTH / 2 else None


def _neighbour(world: np.ndarray, base: int, offset: np.ndarray) -> int | None:
    """The block one `offset` (block lengths) from block `base`, within 0.4 block lengths on
    every axis; beside a block (no y in `offset`) the top block of the column there, at any
    level ("the block just right of the stack"). None if there is none."""
    gap = np.abs(world - (world[base] + offset * BLOCK_LENGTH))  # (N, 3)
    axes = [0, 2] if offset[1] == 0 else [0, 1, 2]
    near = gap[:, axes].max(axis=1) < 0.4 * BLOCK_LENGTH  # (N,)
    near[base] = False
    found = np.flatnonzero(near)
    return int(found[np.argmax(world[found, 1])]) if len(found) else None


_CORNERS = {
    f"{v}-{h}-corner": (
        tuple(
            phrase.format(corner=f"{v} {h}")
            for phrase in (
                "the block in the {corner} corner",
                "the block closest to the {corner} corner",
                "the block nearest the {corner} corner",
                "the {corner} block",
            )
        ),
        _corner(h == "right", v == "top"),
    )
    for v in ("top", "bottom")
    for h in ("left", "right")
}
_FOURTH = {
    f"fourth-{edge}": (
        (f"the fourth block from the {edge}", f"the 4th block from the {edge}"),
        _axis(axis, largest, 3),
    )
    for edge, axis, largest in (
        ("left", 0, False),
        ("right", 0, True),
        ("top", 2, True),
        ("bottom", 2, False),
    )
}
_NEAR = (  # each side of the board: its words after a distance ("two spaces left of"), its step
    ("left", ("to the left of", "left of"), [-1.0, 0.0, 0.0]),
    ("right", ("to the right of", "right of"), [1.0, 0.0, 0.0]),
    ("above", ("above",), [0.0, 0.0, 1.0]),
    ("below", ("below",), [0.0, 0.0, -1.0]),
)


def _spaces(counts: tuple[tuple[int, str], ...]) -> dict:
    """Relations `SIDE-COUNT` ("two spaces left of", "2 spaces left of"): COUNT steps of
    `_NEAR` on each side, for each (count, its word) of `counts`, side by side."""
    return {
        f"{name}-{count}": (
            tuple(
                phrase.format(word=word, count=count, side=side)
                for phrase in (
                    "{word} spaces {side}",
                    "{word} blocks {side}",
                    "{count} spaces {side}",
                )
                for side in sides
            ),
            np.array(offset) * float(count),
        )
        for name, sides, offset in _NEAR
        for count, word in counts
    }


_TWO_SPACES = _spaces(((2, "two"),))
CAREFUL = Grammar(
    descriptors=_more(
        EXTENDED.descriptors,
        {
            **_CORNERS,
            **_FOURTH,
            "tallest-stack": (
                (
                    "the block on top of the tallest stack",
                    "the top block of the tallest stack",
                    "the highest block",
                ),
                _tallest,
            ),
        },
    ),
    relations=_more(
        EXTENDED.relations,
        {
            "left": ("one space to the left of", "one block to the left of"),
            "right": ("one space to the right of", "one block to the right of"),
            "above": ("one space above",),
            "below": ("one space below",),
            **_TWO_SPACES,
        },
    ),
    templates=EXTENDED.templates,
    careful=True,
    neighbours={
        "left-of": (("to the left of", "just left of", "left of"), np.array([-1.0, 0.0, 0.0])),
        "right-of": (
            ("to the right of", "just right of", "right of"),
            np.array([1.0, 0.0, 0.0]),
        ),
        "above": (("above", "just above"), np.array([0.0, 0.0, 1.0])),
        "below": (("below", "just below"), np.array([0.0, 0.0, -1.0])),
        "under": (("under", "beneath", "underneath"), np.array([0.0, -1.0, 0.0])),
    },
    references={"tallest-stack": ("the tallest stack", "the highest stack")},
)
"""The extended grammar read as a careful reader reads (`Grammar.careful`), with the kinds a
careful probe asks: the block nearest each corner, the fourth block from each edge, the top of
the tallest stack, a block described through its neighbour (left, right, above, below or under
a described block), and offsets of one and two spaces on every side."""


ON_BOARD = BOARD_HALF_EXTENT - BLOCK_LENGTH / 2
"""Metres: the farthest a block's centre stands from the board's centre in x or z."""
_COUNTED_RELATIONS = {
    **_spaces(((3, "three"), (4, "four"))),
    **{
        f"{up}-{side}": (
            (
                f"diagonally {up} and to the {side} of",
                f"{up} and to the {side} of",
                f"one space {up} and one to the {side} of",
            ),
            np.array([dx, 0.0, dz]),
        )
        for up, dz in (("above", 1.0), ("below", -1.0))
        for side, dx in (("left", -1.0), ("right", 1.0))
    },
}
COUNTED = Grammar(
    descriptors=CAREFUL.descriptors,
    relations=_COUNTED_RELATIONS,
    templates=CAREFUL.templates,
    careful=True,
    neighbours=CAREFUL.neighbours,
    references=CAREFUL.references,
    on_board=True,
)
"""The careful grammar's blocks placed by counted and diagonal offsets only: three and four
spaces on every side, and one space diagonally, the target on the board. Where the crowd's
target touches no block its sentences count spaces in 40% of cases, and `best` reads them no
better than the rest (research/best-v12-rule.md). `train.synthetic_counted` adds its sentences
beside `train.synthetic`'s, so the careful kinds keep their share; `best` adds 8 per start state
(v14), for the source gain on clear instructions they bring (research/best-v14-rule.md), not for
the crowd's counted targets, which they did not move."""


_SIDES = ("left", "right")
_EDGES = ("left", "right", "top", "bottom")
_RANKS = (("second", "2nd"), ("third", "3rd"), ("fourth", "4th"))
_VARIED_DESCRIPTORS = {
    **{
        f"{side}most": (
            f"the block farthest to the {side}",
            f"the block all the way to the {side}",
            f"the block which is furthest {side}",
            f"the block most to the {side}",
            f"the furthest {side} block",
        )
        for side in _SIDES
    },
    **{
        f"{edge}most": (
            f"the block farthest toward the {edge}",
            f"the block nearest to the {edge}",
            f"the block which is closest to the {edge}",
            f"the block most to the {edge}",
            f"the {edge} most block",
        )
        for edge in ("top", "bottom")
    },
    "centre": (
        "the block closest to the centre",
        "the block nearest to the center",
        "the block which is closest to the middle",
        "the block in the center",
        "the centre block",
        "the block in the centre",
    ),
    **{  # the second, third and fourth block from each edge
        f"{rank}-{edge}": (
            f"the {short} block from the {edge}",
            f"the {rank} block counting from the {edge}",
            f"the block which is {rank} from the {edge}",
        )
        + (
            (f"the {rank} {edge}most block", f"the {short} {edge}most block")
            if edge in _SIDES
            else ()
        )
        for rank, short in _RANKS
        for edge in _EDGES
    },
    **{
        f"{side}-{row}": (
            f"the {side}most block on {words}",
            f"the block furthest {side} in {words}",
            f"the block farthest to the {side} in {words}",
        )
        for side in _SIDES
        for row, words in (
            ("top-row", "the row nearest the top"),
            ("bottom-row", "the row nearest the bottom"),
            ("second-top-row", "the 2nd row from the top"),
            ("second-bottom-row", "the 2nd row from the bottom"),
        )
    },
    **{
        f"{v}-{h}-corner": (
            f"the block nearest to the {v} {h} corner",
            f"the block which is closest to the {v} {h} corner",
            f"the block by the {v} {h} corner",
            f"the {v} {h} corner block",
        )
        for v in ("top", "bottom")
        for h in _SIDES
    },
    "tallest-stack": (
        "the top block on the tallest stack",
        "the topmost block of the tallest stack",
        "the block on the highest stack",
        "the block stacked highest",
    ),
}
_VARIED_RELATIONS = {
    **{  # one block away on each side of the board
        name: tuple(
            phrase.format(side=side)
            for phrase in ("just {side}", "a block {side}", "one unit {side}", "one spot {side}")
            for side in sides
        )
        for name, sides, _ in _NEAR
    },
    "on": ("stacked on top of", "onto the top of", "resting on", "directly on top of"),
    **{  # two blocks away
        f"{name}-2": tuple(
            phrase.format(side=sides[0])
            for phrase in (
                "two units {side}",
                "two spots {side}",
                "2 blocks {side}",
                "two block lengths {side}",
            )
        )
        for name, sides, _ in _NEAR
    },
}
VARIED = Grammar(
    descriptors=_more(CAREFUL.descriptors, _VARIED_DESCRIPTORS, distinct=True),
    relations=_more(CAREFUL.relations, _VARIED_RELATIONS, distinct=True),
    templates=CAREFUL.templates
    + (
        "set {s} {r} {t}",
        "position {s} {r} {t}",
        "bring {s} {r} {t}",
        "carry {s} {r} {t}",
        "relocate {s} {r} {t}",
        "now move {s} {r} {t}",
        "can you move {s} {r} {t}",
        "take {s} and move it {r} {t}",
        "get {s} and put it {r} {t}",
        "pick {s} up and move it {r} {t}",
        "{s} needs to be {r} {t}",
        "{s} must be moved {r} {t}",
        "{s} moves {r} {t}",
        "lay {s} {r} {t}",
    ),
    careful=True,
    neighbours=_more(
        CAREFUL.neighbours,
        {
            **{
                f"{side}-of": (
                    f"directly to the {side} of",
                    f"immediately {side} of",
                    f"which is just {side} of",
                )
                for side in _SIDES
            },
            **{side: (f"directly {side}", f"which is just {side}") for side in ("above", "below")},
            "under": ("directly under", "which is under", "directly beneath"),
        },
        distinct=True,
    ),
    references={
        "tallest-stack": CAREFUL.references["tallest-stack"]
        + ("the biggest stack", "the tallest pile", "the largest stack")
    },
)
"""The careful grammar's kinds, each in about twice the phrasings and templates (beyond the
paper): the same descriptors, relations and neighbours, so the same blocks, targets and share
of kinds. Its additions share no phrasing or template, and no word outside the careful
grammar, with the paraphrased grammars below, which stay a measure of phrasings never trained
on (tests/test_beyond.py). "right" is never an intensifier here ("right above"): the mirror
augmentation would read it as a side."""


GRAMMARS = {
    SyntheticGrammar.BASE: Grammar(DESCRIPTORS, RELATIONS, TEMPLATES),
    SyntheticGrammar.EXTENDED: EXTENDED,
    SyntheticGrammar.CAREFUL: CAREFUL,
    SyntheticGrammar.VARIED: VARIED,
    SyntheticGrammar.COUNTED: COUNTED,
}
"""`train.synthetic_grammar` -> its Grammar. `base` is the shipped probe set's own."""


def _rephrased(table: dict, phrasings: dict) -> dict:
    """`table`'s entries named in `phrasings`, in `table`'s order, each with its phrasings
    replaced by those given."""
    return {name: (phrasings[name], fn) for name, (_, fn) in table.items() if name in phrasings}


PARAPHRASED = Grammar(
    descriptors=_rephrased(
        DESCRIPTORS,
        {
            "leftmost": ("the block that is furthest to the left", "the block on the extreme left"),
            "rightmost": (
                "the block that is furthest to the right",
                "the block on the extreme right",
            ),
            "topmost": ("the block that is closest to the top", "the block at the very top"),
            "bottommost": (
                "the block that is closest to the bottom",
                "the block at the very bottom",
            ),
            "centre": ("the block that is nearest the middle", "the centermost block"),
            "second-left": ("the block second from the left",),
            "second-right": ("the block second from the right",),
            "second-top": ("the block second from the top",),
            "second-bottom": ("the block second from the bottom",),
        },
    ),
    relations=_rephrased(
        RELATIONS,
        {
            "left": ("to the immediate left of", "on the left side of"),
            "right": ("to the immediate right of", "on the right side of"),
            "on": ("on the top of", "up on top of"),
        },
    ),
    templates=(
        "shift {s} {r} {t}",
        "please put {s} {r} {t}",
        "lift {s} and drop it {r} {t}",
        "{s} should go {r} {t}",
    ),
)
"""The base grammar's descriptors and relations in phrasings and templates that no training
grammar holds: for `probes-paraphrased.jsonl`, which asks whether a model trained on templated
sentences understands them phrased otherwise (as other people's probe sets will be). Never
trained on."""


def _steps(count: str) -> dict:
    """Paraphrased relations `count` steps away on each side of the board ("one", "two")."""
    units = ("step", "place") if count == "one" else ("steps", "places")
    return {
        side if count == "one" else f"{side}-2": tuple(f"{count} {unit} {words}" for unit in units)
        for side, words in (
            ("left", "to the left of"),
            ("right", "to the right of"),
            ("above", "above"),
            ("below", "below"),
        )
    }


_ROW_NAMES = {
    "top-row": "the top row",
    "bottom-row": "the bottom row",
    "second-top-row": "the row second from the top",
    "second-bottom-row": "the row second from the bottom",
}
CAREFUL_PARAPHRASED = Grammar(
    descriptors=_rephrased(
        CAREFUL.descriptors,
        {
            **{name: phrases for name, (phrases, _) in PARAPHRASED.descriptors.items()},
            **{
                f"{rank}-{edge}": (f"the block {rank} from the {edge}",)
                for rank in ("third", "fourth")
                for edge in ("left", "right", "top", "bottom")
            },
            **{
                f"{side}-{row}": (f"the block at the {side} end of {words}",)
                for side in ("left", "right")
                for row, words in _ROW_NAMES.items()
            },
            **{
                f"{v}-{h}-corner": (
                    f"the block that is closest to the {v} {h} corner",
                    f"the block at the {v} {h} corner",
                )
                for v in ("top", "bottom")
                for h in ("left", "right")
            },
            "tallest-stack": ("the block at the top of the tallest tower", "the uppermost block"),
        },
    ),
    relations=_rephrased(
        CAREFUL.relations,
        {
            "on": PARAPHRASED.relations["on"][0],
            **{  # the base paraphrases of left and right, then "one step"
                side: PARAPHRASED.relations.get(side, ((),))[0] + phrases
                for side, phrases in _steps("one").items()
            },
            **_steps("two"),
        },
    ),
    templates=PARAPHRASED.templates,
    careful=True,
    neighbours={
        "left-of": (("on the left side of", "that sits left of"), np.array([-1.0, 0.0, 0.0])),
        "right-of": (("on the right side of", "that sits right of"), np.array([1.0, 0.0, 0.0])),
        "above": (("that sits above",), np.array([0.0, 0.0, 1.0])),
        "below": (("that sits below",), np.array([0.0, 0.0, -1.0])),
        "under": (("supporting", "that holds up"), np.array([0.0, -1.0, 0.0])),
    },
    references={"tallest-stack": ("the tallest tower", "the highest tower")},
)
"""The careful grammar's kinds in phrasings and templates that no training grammar holds (as
`PARAPHRASED` is to the base grammar): `probes-careful-paraphrased.jsonl`. Never trained on."""

_ORDINALS = ("the second", "the third", "the 2nd", "the 3rd")


def _reference(phrase: str) -> str:
    return phrase.replace(" block", " one", 1) if phrase.startswith(_ORDINALS) else phrase


def probes_of_world(
    split: str,
    scene: str,
    start: int,
    world: np.ndarray,
    rng: np.random.Generator,
    canonical: bool = True,
    grammar: Grammar = GRAMMARS[SyntheticGrammar.BASE],
) -> Iterator[Probe]:
    """Every unambiguous (source descriptor, relation, reference descriptor) probe of one world,
    with the source and the reference distinct and the target cell free. `canonical` uses each
    descriptor's first phrasing and the first template; otherwise phrasings are drawn. The
    descriptors, relations and templates are `grammar`'s."""
    descriptors, relations, templates = grammar.descriptors, grammar.relations, grammar.templates
    clear = _clear(world)  # (N,)
    candidates = clear if grammar.careful else clear & (world[:, 1] < BLOCK_LENGTH)  # (N,)
    # Each descriptor's block, and the rounded world, once per world (the trainer of `best`
    # builds 14,000 candidate probes before its first epoch).
    described = {name: fn(world, candidates) for name, (_, fn) in descriptors.items()}
    phrasings = {name: phrases for name, (phrases, _) in descriptors.items()}
    for base_name, base in list(described.items()):  # through a neighbour, one step
        if base is None or base_name in grammar.references:  # not "the block under the stack"
            continue
        for near, (near_phrases, offset) in grammar.neighbours.items():
            name = f"{near}-{base_name}"
            described[name] = _neighbour(world, base, offset)
            phrasings[name] = tuple(
                f"the block {n} {_reference(b)}" for n in near_phrases for b in phrasings[base_name]
            )
    as_reference = {**phrasings, **grammar.references}
    rounded = np.round(world, 4).tolist()
    offsets = np.stack([offset for _, offset in relations.values()]) * BLOCK_LENGTH  # (R, 3)
    on_table = np.array([offset[1] == 0 for _, offset in relations.values()])  # (R,) side ones
    found = []  # (source descriptor, source, relation, reference descriptor, target)
    for src_name, source in described.items():
        if source is None or not clear[source]:
            continue
        others = np.delete(world, source, axis=0)  # (N - 1, 3)
        for ref_name, reference in described.items():
            if reference is None or reference == source:
                continue
            targets = world[reference] + offsets  # (R, 3): one per relation
            if grammar.careful:  # beside a block is on the table, and a move moves
                targets[on_table, 1] = world[:, 1].min()
            gaps = np.linalg.norm(others[None] - targets[:, None], axis=-1).min(axis=1)  # (R,)
            free = gaps >= 0.6 * BLOCK_LENGTH  # (R,) else the cell is taken
            if grammar.careful:
                free &= np.linalg.norm(targets - world[source], axis=1) >= 0.6 * BLOCK_LENGTH
            if grammar.on_board:  # (R,) the block fits on the board
                free &= (np.abs(targets[:, [0, 2]]) <= ON_BOARD).all(axis=1)
            rounded_targets = np.round(targets, 4).tolist()
            for rel, target, ok in zip(relations, rounded_targets, free, strict=True):
                if ok:
                    found.append((src_name, source, rel, ref_name, target))
    # Four phrasing draws per probe, in sentence order: template, source, relation, reference.
    # One rng.integers call over all of them is the stream that one rng.choice(options) per
    # draw gives (rng.choice draws rng.integers(len(options))), at a fraction of the cost.
    sizes = [
        (len(templates), len(phrasings[s]), len(relations[r][0]), len(as_reference[t]))
        for s, _, r, t, _ in found
    ]
    draws = np.zeros((len(found), 4), dtype=np.int64)
    if not canonical and found:
        draws = rng.integers(0, np.array(sizes).reshape(-1)).reshape(-1, 4)
    for (src_name, source, rel, ref_name, target), (tpl, s, r, t) in zip(
        found, draws.tolist(), strict=True
    ):
        text = templates[tpl].format(
            s=phrasings[src_name][s],
            r=relations[rel][0][r],
            t=_reference(as_reference[ref_name][t]),
        )
        yield Probe(
            split=split,
            scene=scene,
            start=start,
            kind=f"{src_name}|{rel}|{ref_name}",
            instruction=text,
            world=rounded,
            source=int(source),
            target=target,
        )


def _is_core(kind: str) -> bool:
    """Whether a probe kind is of the extended grammar's descriptors and relations."""
    source, relation, reference = kind.split("|")
    return {source, reference} <= EXTENDED.descriptors.keys() and relation in EXTENDED.relations


def build_probes(
    split_worlds: dict[str, list[tuple[str, int, np.ndarray]]],
    per_world: int = 3,
    seed: int = 0,
    canonical: bool = True,
    grammar: Grammar = GRAMMARS[SyntheticGrammar.BASE],
    core: float = 0.0,
) -> list[Probe]:
    """`per_world` probes drawn from each world's candidates (in `grammar`), deterministically.
    With `core` > 0, round(core * per_world) of a world's are drawn from its candidates of the
    extended grammar's kinds (`_is_core`) and the rest from the others, each part topped up from
    the other where it has too few: a grammar of many more kinds keeps the common ones common."""
    if "test" in split_worlds:
        raise ValueError("probes are never built from test worlds")
    rng = np.random.default_rng(seed)
    probes = []
    for split, worlds in split_worlds.items():
        for scene, start, world in worlds:
            candidates = list(probes_of_world(split, scene, start, world, rng, canonical, grammar))
            if not candidates:
                continue
            n = min(per_world, len(candidates))
            if core > 0:
                is_core = np.array([_is_core(p.kind) for p in candidates])  # (C,)
                groups = [np.flatnonzero(is_core), np.flatnonzero(~is_core)]
                want = min(round(core * per_world), len(groups[0]))
                want = max(want, n - len(groups[1]))  # top the core part up if the rest is short
                pick = np.r_[
                    rng.choice(groups[0], want, replace=False),
                    rng.choice(groups[1], n - want, replace=False),
                ]
            else:
                pick = rng.choice(len(candidates), n, replace=False)
            probes += [candidates[i] for i in sorted(pick)]
    return probes
