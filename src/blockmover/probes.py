"""A probe set: clear, templated instructions whose answers follow from the geometry alone.

The crowd's sentences mix habits with meaning; a probe asks one thing plainly ("move the
leftmost block to the right of the block nearest the centre") in a real world of the train or
dev split, and its answer is computed from the blocks' positions. It shows whether a model
understands the words. Probes are never built from test worlds. The descriptors, relations
and templates are `blockmover.grammar`'s, which the templated training sentences also use
(`blockmover.augment`); this module holds the probe files and their scoring, and keeps the
grammar's names (and `synthetic_examples`) importable from here.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from blockmover.augment import synthetic_examples
from blockmover.config import SyntheticGrammar
from blockmover.constants import BLOCK_LENGTH
from blockmover.files import write_file
from blockmover.grammar import (
    CAREFUL,
    CAREFUL_PARAPHRASED,
    DESCRIPTORS,
    EXTENDED,
    GRAMMARS,
    MARGIN,
    PARAPHRASED,
    RELATIONS,
    TEMPLATES,
    Grammar,
    Probe,
    _clear,
    _reference,
    build_probes,
    probes_of_world,
)

__all__ = [
    "CAREFUL",
    "CAREFUL_FILE",
    "CAREFUL_PARAPHRASED",
    "CAREFUL_PARAPHRASED_FILE",
    "DESCRIPTORS",
    "EXTENDED",
    "GRAMMARS",
    "MARGIN",
    "PARAPHRASED",
    "PARAPHRASED_FILE",
    "RELATIONS",
    "SHIPPED",
    "TEMPLATES",
    "Grammar",
    "Probe",
    "_clear",
    "_reference",
    "build_probe_file",
    "build_probes",
    "probe_errors",
    "probes_of_world",
    "read_probes",
    "score_probes",
    "synthetic_examples",
    "write_probes",
]

PARAPHRASED_FILE = Path(__file__).with_name("probes-paraphrased.jsonl")

CAREFUL_PARAPHRASED_FILE = Path(__file__).with_name("probes-careful-paraphrased.jsonl")
"""The careful probes' kinds in phrasings no training grammar holds (`CAREFUL_PARAPHRASED`)."""

CAREFUL_FILE = Path(__file__).with_name("probes-careful.jsonl")
"""Probes of the careful grammar's kinds (`grammar.CAREFUL`: stack tops, corners, neighbours,
two spaces), phrased as its training sentences are drawn, from another seed: on worlds a run
never trained in (dev worlds, or a k-fold run's held-out fold) they ask whether it learned the
kinds rather than the sentences."""

SHIPPED = Path(__file__).with_name("probes.jsonl")
"""The probe set that ships with blockmover (3 probes per start state of train and dev)."""


def build_probe_file(
    path: Path = SHIPPED,
    data_dir: str | Path | None = None,
    grammar: Grammar = GRAMMARS[SyntheticGrammar.BASE],
    per_world: int = 3,
    canonical: bool = True,
    seed: int = 0,
) -> list[Probe]:
    """Rebuild a probe file from the train and dev scene files (never test): the shipped set by
    default, `PARAPHRASED_FILE` with `grammar=PARAPHRASED, canonical=False`, `CAREFUL_FILE` with
    `grammar=CAREFUL, canonical=False, seed=1` (and `CAREFUL_PARAPHRASED_FILE` with
    `grammar=CAREFUL_PARAPHRASED`)."""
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
    probes = build_probes(worlds, per_world, seed, canonical, grammar)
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


if __name__ == "__main__":  # python -m blockmover.probes: rebuild the shipped files
    print(f"wrote {len(build_probe_file())} probes to {SHIPPED}")
    paraphrased = build_probe_file(PARAPHRASED_FILE, grammar=PARAPHRASED, canonical=False)
    print(f"wrote {len(paraphrased)} probes to {PARAPHRASED_FILE}")
    careful = build_probe_file(CAREFUL_FILE, grammar=CAREFUL, canonical=False, seed=1)
    print(f"wrote {len(careful)} probes to {CAREFUL_FILE}")
    careful_paraphrased = build_probe_file(
        CAREFUL_PARAPHRASED_FILE, grammar=CAREFUL_PARAPHRASED, canonical=False, seed=1
    )
    print(f"wrote {len(careful_paraphrased)} probes to {CAREFUL_PARAPHRASED_FILE}")
