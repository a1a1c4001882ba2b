"""The Python API: `blockmover.load(run_dir)` and `.predict(world, instruction)`.

A world is a list of blocks `[x, y, z]` in metres (x right, z towards the top of the board,
y height: 0.0762 on the table, +0.1524 per level), as in the Bisk et al. data. Its blocks may carry
labels, one string per block (`labels=["heineken", "hp", ...]`, as the labeled data's digits and
logos); a model trained with `model.block_labels` reads them, any other reads every block as blank.

    >>> model = blockmover.load("runs/full-0")            # or a list of run folders: an ensemble
    >>> result = model.predict(world, "move the top left block below the rightmost one")
    >>> result.source, result.target, result.placed_target, result.unknown_words

`target` is the model's raw target; `placed_target` is where a block can actually go, the nearest
pose resting on the table or on a block (`blockmover.placement`). `load(..., readout=...)` (or
`predict(..., readout=...)`) reads the target by `expectation` (E[R] + mu_o), `most-probable`
(r* + mu_o, against the one reference the model believes most) or `grid` (E[R] + mu_o on the
labeled data's lattice) instead of the run's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from blockmover import worlds
from blockmover.config import MirrorAverage, TargetReadout
from blockmover.constants import LABELED_TABLE_Y, MAX_BLOCKS, TABLE_Y
from blockmover.data import collate
from blockmover.errors import InputError
from blockmover.evaluate import load_runs
from blockmover.model.output import readout_of
from blockmover.predict import TrainedModel, predict, readout_choice, shipped_runs
from blockmover.worlds import check_labels

__all__ = ["MAX_BLOCKS", "BlockMover", "DictPredictor", "Result", "check_world", "load"]


@dataclass
class Result:
    """What the model decided for one world and instruction, and why (positions in metres)."""

    source: int  # index of the block to move
    source_probs: list[float]  # P(S = b_i | I), one per block
    reference: int  # the most probable reference block (the sampling model's chosen one)
    reference_probs: list[float]  # P(R = b_i | I)
    offset: list[float]  # mu_o, [x, y, z]
    target: list[float]  # where the source goes, [x, y, z]: the raw target
    placed_target: list[float]  # the raw target moved to the nearest pose a block can occupy
    target_mode: str  # "expectation": t = E[R] + mu_o; "sampling": t = reference + mu_o (the
    # read-out used)
    unknown_words: list[str]  # words the model never saw in training (read as <unk>)
    words: list[str]  # the instruction's tokens
    labels: list[str] | None = None  # the blocks' labels as given (None: blank blocks)
    source_word_weights: list[float] | None = None  # dual attention: a_{source, t} over words
    reference_word_weights: list[float] | None = None
    readout: str = TargetReadout.EXPECTATION.value  # the read-out used (`predict.READOUTS`)
    mirror_average: str = MirrorAverage.NONE.value  # how the world was read: as given (none),
    # or also mirrored left to right, the readings averaged (every, sides; `model.mirror_average`)

    def to_dict(self) -> dict:
        return asdict(self)


def check_world(world: object) -> np.ndarray:
    """A list of [x, y, z] -> (N, 3) float array, or `WorldError` (a ValueError) saying which
    block and coordinate is wrong and what is allowed (`blockmover.worlds.check_world`)."""
    return np.asarray(worlds.check_world(world), dtype=np.float64)


def _reading(members: list[TrainedModel]) -> str:
    """How the members read each world (`model.mirror_average`): their common value, or
    `mixed` for an ensemble whose runs read differently."""
    readings = {MirrorAverage(m.config.model.mirror_average).value for m in members}
    return readings.pop() if len(readings) == 1 else "mixed"


def _target_mode(readout: TargetReadout) -> str:
    # grid is t_E snapped: an expectation target
    return "sampling" if readout == TargetReadout.MOST_PROBABLE else "expectation"


class BlockMover:
    """One trained run, or the mean ensemble of several.

    `readout` (`expectation`, `most-probable` or `grid`) reads every member's target that way; None
    keeps each run's own (`loss.readout`). `table_y` is the height of a block on the table, in
    metres, which placement rests blocks on. `labeled`, if given, loads the members that read
    worlds whose blocks carry labels (the shipped `labeled` weights); it is called on the first
    such world, so a blank-only user never loads them.
    """

    max_blocks = MAX_BLOCKS

    def __init__(
        self,
        members: list[TrainedModel],
        readout: str | TargetReadout | None = None,
        table_y: float = TABLE_Y,
        labeled: Callable[[], list[TrainedModel]] | None = None,
    ):
        self.members = members
        self.vocab = members[0].vocab
        self.readout_asked = readout_choice(readout)
        self.table_y = table_y
        # The read-out names the mode (`loss.readout`; a sampling model may be read by E[R]).
        self.readout = self.readout_asked or readout_of(members[0].config.loss)
        self.target_mode = _target_mode(self.readout)
        self.mirror_average = _reading(members)
        self._load_labeled = labeled
        self._labeled: BlockMover | None = None

    def for_labeled_worlds(self) -> BlockMover:
        """The mover that answers for worlds whose blocks carry labels: this one, or the
        `labeled` members, loaded once."""
        if self._load_labeled is None:
            return self
        if self._labeled is None:
            self._labeled = BlockMover(self._load_labeled(), self.readout_asked, self.table_y)
        return self._labeled

    def predict(
        self,
        world: list[list[float]],
        instruction: str,
        labels: list[str] | None = None,
        readout: str | None = None,
    ) -> Result:
        """One world and instruction; `labels` one per block (None: blank blocks); `readout`
        overrides the model's for this prediction."""
        given: list[list[str] | None] | None = None if labels is None else [labels]
        return self.predict_many([world], [instruction], given, readout)[0]

    def predict_many(
        self,
        worlds: list[list[list[float]]],
        instructions: list[str],
        labels: list[list[str] | None] | None = None,
        readout: str | None = None,
    ) -> list[Result]:
        """Batched: one forward pass per member for all the instructions. `labels`: per world,
        one label per block or None (blank blocks)."""
        asked = readout_choice(readout) or self.readout_asked
        if len(worlds) != len(instructions):
            raise InputError(f"{len(worlds)} worlds but {len(instructions)} instructions")
        if labels is not None and len(labels) != len(worlds):
            raise InputError(f"{len(worlds)} worlds but {len(labels)} lists of labels")
        arrays = [check_world(w) for w in worlds]
        named = [
            check_labels(given, len(array))
            for given, array in zip(labels or [None] * len(arrays), arrays, strict=True)
        ]
        for text in instructions:
            if not isinstance(text, str) or not text.strip():
                raise InputError("an instruction is a non-empty string")
        rows = [i for i, given in enumerate(named) if given is not None]
        if self._load_labeled is None or not rows:
            return self._answer(arrays, instructions, named, asked)
        labeled = self.for_labeled_worlds()
        results: list[Result | None] = [None] * len(arrays)
        for mover, chosen in (
            (labeled, rows),
            (self, [i for i, given in enumerate(named) if given is None]),
        ):
            if chosen:
                answers = mover._answer(
                    [arrays[i] for i in chosen],
                    [instructions[i] for i in chosen],
                    [named[i] for i in chosen],
                    asked,
                )
                for i, answer in zip(chosen, answers, strict=True):
                    results[i] = answer
        return [r for r in results if r is not None]

    def _answer(
        self,
        arrays: list[np.ndarray],
        instructions: list[str],
        named: list[list[str] | None],
        asked: TargetReadout | None,
    ) -> list[Result]:
        """Checked worlds, instructions and labels -> this mover's results, in order."""
        used = asked or self.readout
        # Each instruction is tokenised once, for its ids, its words and its unknown words.
        tokens = [self.vocab.tokens(t) for t in instructions]
        batch = collate(
            arrays,
            [self.vocab.ids(words) for words in tokens],
            labels=[self.vocab.label_ids(given) for given in named],
            spelled=[
                self.vocab.spelled(words, given) for words, given in zip(tokens, named, strict=True)
            ],
        )
        # Labeled worlds (the labeled data's blocks) stand on a table at LABELED_TABLE_Y.
        labeled = all(given is not None for given in named)
        table_y = LABELED_TABLE_Y if labeled and self.table_y == TABLE_Y else self.table_y
        pred = predict(self.members, batch, readout=asked, table_y=table_y)
        results = []
        for i, (array, words) in enumerate(zip(arrays, tokens, strict=True)):
            n = len(array)
            weights = {}
            source_weights, reference_weights = (
                pred.source_word_weights,
                pred.reference_word_weights,
            )
            if source_weights is not None and reference_weights is not None:
                weights = {
                    "source_word_weights": _floats(source_weights[i, : len(words)]),
                    "reference_word_weights": _floats(reference_weights[i, : len(words)]),
                }
            results.append(
                Result(
                    source=int(pred.source[i]),
                    source_probs=_floats(pred.source_probs[i, :n]),
                    reference=int(pred.reference[i]),
                    reference_probs=_floats(pred.reference_probs[i, :n]),
                    offset=_floats(pred.offset[i]),
                    target=_floats(pred.target[i]),
                    placed_target=_floats(pred.placed_target[i]),
                    target_mode=_target_mode(used),
                    unknown_words=self.vocab.unseen(words),
                    words=words,
                    labels=named[i],
                    readout=used.value,
                    mirror_average=self.mirror_average,
                    **weights,
                )
            )
        return results


class DictPredictor:
    """The server's Predictor: BlockMover results as plain dicts."""

    def __init__(self, mover: BlockMover) -> None:
        self.mover = mover
        self.max_blocks = mover.max_blocks
        self.readout = mover.readout.value  # the read-out of a request that names none

    def predict(
        self,
        world: list[list[float]],
        instruction: str,
        labels: list[str] | None = None,
        readout: str | None = None,
    ) -> dict:
        return self.mover.predict(world, instruction, labels, readout).to_dict()


def _floats(values: np.ndarray) -> list[float]:
    """Rounded; a non-finite value stays as it is (the server refuses to send it)."""
    return [round(float(v), 6) for v in values]


def load(
    run_dirs: str | Path | list[str | Path] | None = None,
    device: str | torch.device = "cpu",
    readout: str | None = None,
    mirror_average: str | None = None,
) -> BlockMover:
    """A trained run folder (or several, for their ensemble), ready to predict; with none, the
    weights shipped inside the package: `best` for blank worlds (three seeds as one model) and,
    for worlds whose blocks carry labels, `labeled` (`predict.SHIPPED_WEIGHTS`; loaded on the
    first such world).
    `readout`: `expectation`, `most-probable` or `grid` to read the target that way, None for the run's
    own (`loss.readout`). `mirror_average`: `none` (one reading, the faster), `every` or `sides`
    to read each world that way (`model.mirror_average`), None for the run's own."""
    if isinstance(run_dirs, (str, Path)):
        run_dirs = [run_dirs]
    chosen = readout_choice(readout)  # checked before any weights are read
    members = load_runs(list(run_dirs or []), device, mirror_average=mirror_average)
    labeled = None if run_dirs else shipped(device, mirror_average)
    return BlockMover(members, chosen, labeled=labeled)


def shipped(
    device: str | torch.device = "cpu", mirror_average: str | None = None
) -> Callable[[], list[TrainedModel]] | None:
    """A loader of the shipped weights for labeled worlds, for a BlockMover without run folders,
    reading worlds as `mirror_average` says (None: as they were trained to); None when they
    are the blank worlds' own (an install without `labeled` weights)."""
    if shipped_runs("labeled") == shipped_runs("blank"):
        return None
    return lambda: load_runs([], device, dataset="labeled", mirror_average=mirror_average)
