"""A probe set: clear, templated instructions whose answers follow from the geometry alone.

The crowd's sentences mix habits with meaning; a probe asks one thing plainly ("move the
leftmost block to the right of the block nearest the centre") in a real world of the train or
dev split, and its answer is computed from the blocks' positions. It shows whether a model
understands the words. Probes are never built from test worlds.

Axes as in the data: "left"/"right" is -x/+x, "top"/"bottom" of the board is +z/-z, "on top of" is
one level up (+y). A descriptor is used only where its block is unambiguous: the winner beats the
runner-up by at least `MARGIN` block lengths.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from blockmover.config import SyntheticGrammar
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import Example
from blockmover.files import write_file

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
    block lengths)) and templates with {s}, {r} and {t} slots."""

    descriptors: dict
    relations: dict
    templates: tuple[str, ...]


def _more(table: dict, extra: dict) -> dict:
    """`table` with each entry's phrasings extended by `extra[name]` (a tuple of phrasings) or,
    for a name not in `table`, `extra[name]` (a whole entry) added."""
    merged = {name: (phrases + extra.get(name, ()), fn) for name, (phrases, fn) in table.items()}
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
    # +z 5 (README "Deviations and choices").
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
GRAMMARS = {
    SyntheticGrammar.BASE: Grammar(DESCRIPTORS, RELATIONS, TEMPLATES),
    SyntheticGrammar.EXTENDED: EXTENDED,
}
"""`train.synthetic_grammar` -> its Grammar. `base` is the shipped probe set's own."""


def _rephrased(table: dict, phrasings: dict) -> dict:
    """`table`'s entries named in `phrasings`, each with its phrasings replaced by those given."""
    return {name: (phrases, table[name][1]) for name, phrases in phrasings.items()}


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
PARAPHRASED_FILE = Path(__file__).with_name("probes-paraphrased.jsonl")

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
    candidates = _clear(world) & (world[:, 1] < BLOCK_LENGTH)  # (N,) clear, on the table
    # Each descriptor's block, and the rounded world, once per world (the trainer of `best`
    # builds 14,000 candidate probes before its first epoch).
    described = {name: fn(world, candidates) for name, (_, fn) in descriptors.items()}
    rounded = np.round(world, 4).tolist()
    offsets = np.stack([offset for _, offset in relations.values()]) * BLOCK_LENGTH  # (R, 3)
    found = []  # (source descriptor, source, relation, reference descriptor, target)
    for src_name, source in described.items():
        if source is None:
            continue
        others = np.delete(world, source, axis=0)  # (N - 1, 3)
        for ref_name, reference in described.items():
            if reference is None or reference == source:
                continue
            targets = world[reference] + offsets  # (R, 3): one per relation
            gaps = np.linalg.norm(others[None] - targets[:, None], axis=-1).min(axis=1)  # (R,)
            rounded_targets = np.round(targets, 4).tolist()
            for rel, target, gap in zip(relations, rounded_targets, gaps, strict=True):
                if gap >= 0.6 * BLOCK_LENGTH:  # else the cell is taken
                    found.append((src_name, source, rel, ref_name, target))
    # Four phrasing draws per probe, in sentence order: template, source, relation, reference.
    # One rng.integers call over all of them is the stream that one rng.choice(options) per
    # draw gives (rng.choice draws rng.integers(len(options))), at a fraction of the cost.
    sizes = [
        (len(templates), len(descriptors[s][0]), len(relations[r][0]), len(descriptors[t][0]))
        for s, _, r, t, _ in found
    ]
    draws = np.zeros((len(found), 4), dtype=np.int64)
    if not canonical and found:
        draws = rng.integers(0, np.array(sizes).reshape(-1)).reshape(-1, 4)
    for (src_name, source, rel, ref_name, target), (tpl, s, r, t) in zip(
        found, draws.tolist(), strict=True
    ):
        text = templates[tpl].format(
            s=descriptors[src_name][0][s],
            r=relations[rel][0][r],
            t=_reference(descriptors[ref_name][0][t]),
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


def build_probes(
    split_worlds: dict[str, list[tuple[str, int, np.ndarray]]],
    per_world: int = 3,
    seed: int = 0,
    canonical: bool = True,
    grammar: Grammar = GRAMMARS[SyntheticGrammar.BASE],
) -> list[Probe]:
    """`per_world` probes drawn from each world's candidates (in `grammar`), deterministically."""
    if "test" in split_worlds:
        raise ValueError("probes are never built from test worlds")
    rng = np.random.default_rng(seed)
    probes = []
    for split, worlds in split_worlds.items():
        for scene, start, world in worlds:
            candidates = list(probes_of_world(split, scene, start, world, rng, canonical, grammar))
            if candidates:
                pick = rng.choice(len(candidates), min(per_world, len(candidates)), replace=False)
                probes += [candidates[i] for i in sorted(pick)]
    return probes


SHIPPED = Path(__file__).with_name("probes.jsonl")
"""The probe set that ships with blockmover (3 probes per start state of train and dev)."""


def build_probe_file(
    path: Path = SHIPPED,
    data_dir: str | Path | None = None,
    grammar: Grammar = GRAMMARS[SyntheticGrammar.BASE],
    per_world: int = 3,
    canonical: bool = True,
) -> list[Probe]:
    """Rebuild a probe file from the train and dev scene files (never test): the shipped set by
    default, `PARAPHRASED_FILE` with `grammar=PARAPHRASED, canonical=False`."""
    from blockmover.data import SPLIT_FILES, read_scenes
    from blockmover.download import data_file

    worlds = {}
    for split in ("train", "dev"):
        scenes = read_scenes(data_file(SPLIT_FILES[split], data_dir))
        worlds[split] = [
            (scene["filename"], move["start"], np.asarray(scene["states"][move["start"]]))
            for scene in scenes
            for move in scene["notes"]
        ]
    probes = build_probes(worlds, per_world, canonical=canonical, grammar=grammar)
    write_probes(probes, path)
    return probes


def write_probes(probes: list[Probe], path: Path) -> None:
    write_file(path, "".join(json.dumps(asdict(p)) + "\n" for p in probes))


def read_probes(path: Path) -> list[Probe]:
    return [Probe(**json.loads(line)) for line in path.read_text().splitlines() if line.strip()]


def probe_errors(probes: list[Probe], predict_many: Callable) -> tuple[np.ndarray, np.ndarray]:
    """(P,) whether each probe's source is right and (P,) its target distance (block lengths).
    `predict_many(worlds, instructions)` returns results with `.source` and `.target` (the
    Python API's BlockMover.predict_many)."""
    results = predict_many([p.world for p in probes], [p.instruction for p in probes])
    source = np.array([r.source == p.source for r, p in zip(results, probes, strict=True)])
    dist = np.array(
        [
            np.linalg.norm(np.subtract(r.target, p.target)) / BLOCK_LENGTH
            for r, p in zip(results, probes, strict=True)
        ]
    )
    return source, dist


def score_probes(probes: list[Probe], predict_many: Callable) -> dict[str, float]:
    """Source accuracy and target mean distance (block lengths) of a predictor on the probes,
    overall and per relation (`probe_errors`)."""
    source, dist = probe_errors(probes, predict_many)
    scores = {
        "n": len(probes),
        "source_acc": float(source.mean()),
        "target_mean": float(dist.mean()),
    }
    relations = np.array([p.kind.split("|")[1] for p in probes])
    for rel in dict.fromkeys(relations.tolist()):  # in order of first appearance
        scores[f"target_mean_{rel}"] = float(dist[relations == rel].mean())
    return scores


def synthetic_examples(
    examples: list[Example],
    per_world: int,
    seed: int = 0,
    grammar: SyntheticGrammar = SyntheticGrammar.BASE,
) -> list[Example]:
    """Templated training examples (beyond the paper): `per_world` probes of `grammar` with drawn
    phrasings in each distinct start state of `examples` (train worlds only), as data.Example."""
    worlds, seen = [], set()
    for ex in examples:
        if (ex.scene, ex.start) not in seen:
            seen.add((ex.scene, ex.start))
            worlds.append((ex.scene, ex.start, ex.world))
    probes = build_probes({"train": worlds}, per_world, seed, False, GRAMMARS[grammar])
    return [
        Example(
            f"synthetic:{p.scene}",
            p.start,
            100 + i,
            p.instruction,
            np.asarray(p.world),
            p.source,
            np.asarray(p.target),
        )
        for i, p in enumerate(probes)
    ]


if __name__ == "__main__":  # python -m blockmover.probes: rebuild the shipped files
    print(f"wrote {len(build_probe_file())} probes to {SHIPPED}")
    paraphrased = build_probe_file(PARAPHRASED_FILE, grammar=PARAPHRASED, canonical=False)
    print(f"wrote {len(paraphrased)} probes to {PARAPHRASED_FILE}")
