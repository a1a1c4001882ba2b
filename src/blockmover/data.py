"""The Bisk et al. (2016) blank blocks data: scenes -> examples -> padded tensors.

Paper section "Dataset". Each scene file line holds a sequence of world states; each move
(`start` -> `finish`) has 9 instructions. One example is one instruction with the world before the
move, the source block (the block whose position changes most: in `final_13` a second block also
drops by one level) and the target (the source's position after the move).

Coordinates stay in metres here; the model works in block lengths (see `features.py`).
"""

from __future__ import annotations

import gzip
import json
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from blockmover.config import Config
from blockmover.constants import BLOCK_LENGTH
from blockmover.download import data_file
from blockmover.errors import DataError

__all__ = [
    "BLOCK_LENGTH",
    "CHUNK",
    "Batch",
    "Example",
    "Vocab",
    "collate",
    "length_sorted_chunks",
    "load_split",
    "make_batch",
    "selection_splits",
    "split_examples",
    "split_folds",
]

SPLIT_FILES = {
    "train": "trainset_blank.json.gz",
    "dev": "devset_blank.json.gz",
    "test": "testset_blank.json.gz",
}
PAD, UNK = 0, 1


@dataclass(frozen=True)
class Example:
    """One instruction. `world` is (n_blocks, 3) metres in the start state."""

    scene: str
    start: int
    note: int
    instruction: str
    world: np.ndarray
    source: int
    target: np.ndarray

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.scene, self.start, self.note)


def read_scenes(path: Path) -> list[dict]:
    """One JSON object per line, one per scene."""
    try:
        with gzip.open(path, "rt", encoding="utf-8") as handle:
            return [json.loads(line) for line in handle if line.strip()]
    except (OSError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: cannot read it as gzipped JSON lines ({err})") from None


def scene_examples(scene: dict) -> list[Example]:
    """All examples of one scene, in file order."""
    states = [np.asarray(s, dtype=np.float64) for s in scene["states"]]
    examples = []
    for move in scene["notes"]:
        before, after = states[move["start"]], states[move["finish"]]
        displacement = np.linalg.norm(after - before, axis=1)  # (n_blocks,)
        source = int(np.argmax(displacement))
        for note, text in enumerate(move["notes"]):
            examples.append(
                Example(
                    scene=scene["filename"],
                    start=int(move["start"]),
                    note=note,
                    instruction=text,
                    world=before,
                    source=source,
                    target=after[source].copy(),
                )
            )
    return examples


def load_split(split: str, data_dir: str | Path | None = None) -> list[Example]:
    """Examples of `train`, `dev` or `test` (2493 / 360 / 720 instructions)."""
    if split not in SPLIT_FILES:
        raise DataError(f"unknown split '{split}': use one of {', '.join(SPLIT_FILES)}")
    path = data_file(SPLIT_FILES[split], data_dir)
    return [ex for scene in read_scenes(path) for ex in scene_examples(scene)]


_TOKEN = re.compile(r"[a-z]+|\d+|[^\sa-z\d]")


def split_folds(
    examples: list[Example], folds: int, fold: int
) -> tuple[list[Example], list[Example]]:
    """(training part, held-out part) of a scene-grouped k-fold: the scenes, sorted by name, go
    to folds in turn (scene i to fold i mod `folds`), and fold `fold` is held out. All moves and
    instructions of a scene stay together, so the held-out scenes are new worlds, as dev's are.
    Beyond the paper: the steadier second check of docs/best.md."""
    scenes = sorted({ex.scene for ex in examples})
    if not 2 <= folds <= len(scenes) or not 0 <= fold < folds:
        raise DataError(
            f"fold {fold} of {folds}: give 2 to {len(scenes)} folds, fold 0 to folds - 1"
        )
    held = {scene for i, scene in enumerate(scenes) if i % folds == fold}
    return [ex for ex in examples if ex.scene not in held], [
        ex for ex in examples if ex.scene in held
    ]


def selection_splits(
    cfg: Config, data_dir: str | Path | None = None
) -> tuple[list[Example], list[Example]]:
    """(training examples, selection examples) of a run: train and dev, or with `train.folds`
    = K the other folds of train and its fold `train.fold`. Test is never read."""
    train_examples = load_split("train", data_dir)
    if cfg.train.folds:
        return split_folds(train_examples, cfg.train.folds, cfg.train.fold)
    return train_examples, load_split("dev", data_dir)


HELDOUT = "heldout"
"""The split name of a k-fold run's held-out train scenes (`evaluate RUN --split heldout`)."""


def split_examples(
    split: str, configs: list[Config], data_dir: str | Path | None = None
) -> list[Example]:
    """The examples of `split` for runs of these configs: a data split, or `heldout`, the fold
    the k-fold runs (all of one fold) were selected on."""
    if split != HELDOUT:
        return load_split(split, data_dir)
    folds = {(c.train.folds, c.train.fold) for c in configs}
    if len(folds) != 1 or not configs[0].train.folds:
        raise DataError(
            "--split heldout scores a k-fold run (train.folds > 0) on its held-out train scenes; "
            "give runs of one fold, or use --split train, dev or test"
        )
    return selection_splits(configs[0], data_dir)[1]


def tokenize(text: str) -> list[str]:
    """Lower-case words, digit runs and single punctuation marks."""
    return _TOKEN.findall(text.lower())


class Vocab:
    """Word ids built on train only; id 0 pads, id 1 is the unknown word."""

    def __init__(self, words: list[str]) -> None:
        self.words = ["<pad>", "<unk>", *words]
        self.index = {w: i for i, w in enumerate(self.words)}

    @classmethod
    def build(cls, instructions: list[str], min_count: int = 1) -> Vocab:
        counts = Counter(tok for text in instructions for tok in tokenize(text))
        return cls(sorted(w for w, c in counts.items() if c >= min_count))

    def __len__(self) -> int:
        return len(self.words)

    def tokens(self, text: str) -> list[str]:
        """The words the model reads (an empty instruction reads as one unknown word)."""
        return tokenize(text) or ["<unk>"]

    def encode(self, text: str) -> list[int]:
        return self.ids(self.tokens(text))

    def ids(self, tokens: list[str]) -> list[int]:
        """Word ids of tokens already made by `tokens` (a caller that needs both tokenises once)."""
        return [self.index.get(tok, UNK) for tok in tokens]

    def unseen(self, tokens: list[str]) -> list[str]:
        """The tokens this vocabulary does not hold (read as <unk>)."""
        return [tok for tok in tokens if tok not in self.index]

    def unknown(self, text: str) -> list[str]:
        return self.unseen(tokenize(text))

    def to_list(self) -> list[str]:
        return self.words[2:]


@dataclass
class Batch:
    """Padded tensors for a set of examples. Lengths in metres, as in the data.

    words (B, L) long, PAD-padded; lengths (B,); world (B, N, 3); block_mask (B, N) bool;
    source (B,) long; target (B, 3).
    """

    words: torch.Tensor
    lengths: torch.Tensor
    world: torch.Tensor
    block_mask: torch.Tensor
    source: torch.Tensor
    target: torch.Tensor

    def __len__(self) -> int:
        return self.words.shape[0]

    @property
    def word_mask(self) -> torch.Tensor:
        return self.words != PAD  # (B, L)

    def index(self, rows: torch.Tensor) -> Batch:
        """A sub-batch, trimmed to its longest instruction."""
        length = int(self.lengths[rows].max())
        return Batch(
            words=self.words[rows, :length],
            lengths=self.lengths[rows],
            world=self.world[rows],
            block_mask=self.block_mask[rows],
            source=self.source[rows],
            target=self.target[rows],
        )

    def to(self, device: torch.device | str) -> Batch:
        return Batch(*(getattr(self, f).to(device) for f in self.__dataclass_fields__))


CHUNK = 64
"""Rows per forward pass in `predict` and in dev scoring. On a 2-core
CPU, 64 ran the 720 test instructions of `full` in 0.26-0.29 s against 0.30-0.36 s at 128 and
0.45 s at 256: a chunk's convolution maps stay in cache. The predictions were bit for bit those
of 128 on dev for the seed-0 runs of the nine paper configs, the two Bisk baselines and `best`,
and on test for all of them but dual and `best` (|difference| <= 1.3e-6: products blocked
differently). A run's dev loss, a sum over chunks, moves in its eighth digit; its weights and
every other dev metric do not."""


def length_sorted_chunks(lengths: torch.Tensor, chunk: int = CHUNK) -> list[torch.Tensor]:
    """Row indices in chunks of similar instruction length: each chunk is cut to its longest
    instruction, so little padding is run (dev scoring in `train` and `predict` share it)."""
    return list(torch.argsort(lengths, stable=True).split(chunk))


def collate(
    worlds: list[np.ndarray],
    word_ids: list[list[int]],
    sources: list[int] | None = None,
    targets: list[np.ndarray] | None = None,
) -> Batch:
    """Pad instructions and worlds of any size into one Batch.

    Built in a few whole-array operations, not a tensor per row: a split of 2,500 instructions
    took 0.3 s row by row, most of a trainer's data preparation.
    """
    size = len(worlds)
    lengths = torch.tensor([len(ids) for ids in word_ids])  # (B,)
    blocks = torch.tensor([len(w) for w in worlds])  # (B,)
    max_len, max_blocks = int(lengths.max()), int(blocks.max())
    words = torch.full((size, max_len), PAD, dtype=torch.long)
    words[torch.arange(max_len) < lengths[:, None]] = torch.tensor(
        [i for ids in word_ids for i in ids], dtype=torch.long
    )  # row by row, each row's ids in order
    # float64 -> float32 rounds to nearest, as torch's conversion does.
    if int(blocks.min()) == max_blocks:  # every world of the data has 10 blocks
        world = np.stack(worlds).astype(np.float32)
    else:
        world = np.zeros((size, max_blocks, 3), dtype=np.float32)
        for row, w in enumerate(worlds):
            world[row, : len(w)] = w
    return Batch(
        words=words,
        lengths=lengths,
        world=torch.from_numpy(world),
        block_mask=torch.arange(max_blocks) < blocks[:, None],
        source=torch.tensor(sources if sources is not None else [0] * size),
        target=torch.as_tensor(
            np.stack(targets) if targets is not None else np.zeros((size, 3)), dtype=torch.float32
        ),
    )


def make_batch(examples: list[Example], vocab: Vocab) -> Batch:
    """The whole split as one padded Batch (done once; training indexes into it)."""
    return collate(
        [ex.world for ex in examples],
        [vocab.encode(ex.instruction) for ex in examples],
        [ex.source for ex in examples],
        [ex.target for ex in examples],
    )


def mirror_table(words: list[str]) -> list[int]:
    """For each vocabulary id, the id of its left/right (east/west) mirror image: itself when it
    has no such word, UNK when the mirror word is not in the vocabulary ("leftward"). For the
    mirror augmentation beyond the paper (`train.mirror`)."""
    swap = {"left": "right", "right": "left", "east": "west", "west": "east"}
    index = {w: i for i, w in enumerate(words)}
    # left/right anywhere in a word ("leftmost"); east/west only as a compass word ("northwest",
    # "easternmost", not "lowest").
    pattern = re.compile(r"left|right|^(?:north|south)?(?:east|west)")
    swap = {**swap, **{p + a: p + b for p in ("north", "south") for a, b in swap.items()}}
    table = []
    for i, word in enumerate(words):
        mirrored = pattern.sub(lambda match: swap[match.group()], word)
        table.append(i if mirrored == word else index.get(mirrored, UNK))
    return table
