"""The Bisk et al. (2016) blocks data: scenes -> examples -> padded tensors.

Paper section "Dataset". Each scene file line holds a sequence of world states; each move
(`start` -> `finish`) has 9 instructions. One example is one instruction with the world before the
move, the source block (the block whose position changes most: in `final_13` a second block also
drops by one level) and the target (the source's position after the move).

Two datasets of the same release (`DATASETS`): `blank`, the paper's 10 identical blank blocks,
and `labeled`, worlds of 8-20 blocks that carry digits or logos (`block_labels`). Of the labeled
moves only the single-block ones (type A0) are examples: an A1/A2 move shifts 2-7 blocks between
two states under several sentences at once, which is no single source and target. The labeled
worlds stand on the table at y = 0.1 m (the blank: 0.0762); they are kept in the data's metres, as
the model reads every height relative to the blocks it places against.

Coordinates stay in metres here; the model works in block lengths (see `features.py`).
"""

from __future__ import annotations

import gzip
import json
import re
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from blockmover.config import Config, LabelSpelling, TrainData
from blockmover.constants import BLOCK_LENGTH
from blockmover.download import data_file
from blockmover.errors import DataError
from blockmover.spelling import SPELLINGS
from blockmover.worlds import LOGOS, block_labels

__all__ = [
    "BLOCK_LENGTH",
    "CHUNK",
    "DATASETS",
    "LOGOS",
    "Batch",
    "Example",
    "Vocab",
    "block_labels",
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
LABELED_SPLIT_FILES = {
    "train": "trainset.json.gz",
    "dev": "devset.json.gz",
    "test": "testset.json.gz",
}
DATASETS: dict[str, dict[str, str]] = {"blank": SPLIT_FILES, "labeled": LABELED_SPLIT_FILES}
"""Dataset name -> split -> file: `blank` (the paper's) and `labeled` (digits and logos)."""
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
    labels: tuple[str, ...] | None = None  # one per block (labeled data), None for blank blocks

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
    """All examples of one scene, in file order: every instruction of its single-block (A0)
    moves, the only kind the blank data has."""
    states = [np.asarray(s, dtype=np.float64) for s in scene["states"]]
    labels = block_labels(scene.get("decoration"), len(states[0]))
    examples = []
    for move in scene["notes"]:
        if move.get("type", "A0") != "A0":
            continue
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
                    labels=labels,
                )
            )
    return examples


def load_split(
    split: str, data_dir: str | Path | None = None, dataset: str = "blank"
) -> list[Example]:
    """Examples of `train`, `dev` or `test` of a dataset: blank 2493 / 360 / 720 instructions,
    labeled (A0 moves) 11871 / 1719 / 3177."""
    if dataset not in DATASETS:
        raise DataError(f"unknown dataset '{dataset}': use one of {', '.join(DATASETS)}")
    files = DATASETS[dataset]
    if split not in files:
        raise DataError(f"unknown split '{split}': use one of {', '.join(files)}")
    path = data_file(files[split], data_dir)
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


TRAIN_DATASETS: dict[TrainData, tuple[str, tuple[str, ...]]] = {
    TrainData.BLANK: ("blank", ("blank",)),
    TrainData.LABELED: ("labeled", ("labeled",)),
    TrainData.BOTH: ("blank", ("blank", "labeled")),
}
"""`train.data` -> (the dataset whose dev split, or k-fold, selects the epoch, the datasets
trained on). `both` mixes the two in one run and selects on the blank task, the harder one; the
labeled worlds, new worlds to the blank task, always train whole."""


def selection_splits(
    cfg: Config, data_dir: str | Path | None = None
) -> tuple[list[Example], list[Example]]:
    """(training examples, selection examples) of a run: train and dev, or with `train.folds`
    = K the other folds of train and its fold `train.fold` (of the selecting dataset). Test is
    never read."""
    selecting, trained = TRAIN_DATASETS[TrainData(cfg.train.data)]
    train_examples = load_split("train", data_dir, selecting)
    if cfg.train.folds:
        train_examples, selection = split_folds(train_examples, cfg.train.folds, cfg.train.fold)
    else:
        selection = load_split("dev", data_dir, selecting)
    for other in trained:
        if other != selecting:
            train_examples = train_examples + load_split("train", data_dir, other)
    return train_examples, selection


HELDOUT = "heldout"
"""The split name of a k-fold run's held-out train scenes (`evaluate RUN --split heldout`)."""


def split_examples(
    split: str, configs: list[Config], data_dir: str | Path | None = None, dataset: str = "blank"
) -> list[Example]:
    """The examples of `split` of `dataset` for runs of these configs: a data split, or
    `heldout`, the fold the k-fold runs (all of one fold) were selected on."""
    if split != HELDOUT:
        return load_split(split, data_dir, dataset)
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
    """Word ids built on train only; id 0 pads, id 1 is the unknown word. `spelling` says which
    sentence words spell a block's label (`model.label_spelling`, `spelling.py`)."""

    def __init__(self, words: list[str], spelling: LabelSpelling = LabelSpelling.EXACT) -> None:
        self.words = ["<pad>", "<unk>", *words]
        self.index = {w: i for i, w in enumerate(self.words)}
        self.spelling = spelling

    @classmethod
    def build(
        cls,
        instructions: list[str],
        min_count: int = 1,
        spelling: LabelSpelling = LabelSpelling.EXACT,
    ) -> Vocab:
        counts = Counter(tok for text in instructions for tok in tokenize(text))
        return cls(sorted(w for w, c in counts.items() if c >= min_count), spelling)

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

    def label_ids(self, labels: tuple[str, ...] | list[str] | None) -> list[list[int]] | None:
        """Each block's label as the word ids of its tokens ("burger king" -> two ids), the
        words this vocabulary does not hold left out (an unknown label names nothing); None for
        a world of blank blocks."""
        if labels is None:
            return None
        return [[self.index[t] for t in tokenize(label) if t in self.index] for label in labels]

    def spelled(
        self, tokens: list[str], labels: tuple[str, ...] | list[str] | None
    ) -> list[list[int]] | None:
        """With `loose` spelling, the positions of the words that spell each block's label
        (`spelling.SPELLINGS`); None for a blank world or `exact` spelling, where the model
        matches word ids against `label_ids` itself (the same positions)."""
        if labels is None or self.spelling == LabelSpelling.EXACT:
            return None
        return SPELLINGS[self.spelling](tokens, [tokenize(label) for label in labels])


@dataclass
class Batch:
    """Padded tensors for a set of examples. Lengths in metres, as in the data.

    words (B, L) long, PAD-padded; lengths (B,); world (B, N, 3); block_mask (B, N) bool;
    source (B,) long; target (B, 3); labels (B, N, K) long, the word ids of each block's label,
    PAD-padded (a blank block is all PAD), or None when every world of the batch is blank;
    spelled (B, N, L) bool, word t spells block i's label (`Vocab.spelled`), or None: the model
    then matches `words` against `labels`.
    """

    words: torch.Tensor
    lengths: torch.Tensor
    world: torch.Tensor
    block_mask: torch.Tensor
    source: torch.Tensor
    target: torch.Tensor
    labels: torch.Tensor | None = None
    spelled: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.words.shape[0]

    @property
    def word_mask(self) -> torch.Tensor:
        return self.words != PAD  # (B, L)

    def index(self, rows: torch.Tensor) -> Batch:
        """A sub-batch, trimmed to its longest instruction and to its largest world (a batch of
        10-block worlds out of a split padded to 20 runs on 10)."""
        length = int(self.lengths[rows].max())
        mask = self.block_mask[rows]
        blocks = int(mask.sum(1).max())
        cut = slice(None) if blocks == mask.shape[1] else slice(0, blocks)
        labels = self.labels
        return Batch(
            words=self.words[rows, :length],
            lengths=self.lengths[rows],
            world=self.world[rows][:, cut],
            block_mask=mask[:, cut],
            source=self.source[rows],
            target=self.target[rows],
            labels=None if labels is None else labels[rows][:, cut],
            spelled=None if self.spelled is None else self.spelled[rows][:, cut, :length],
        )

    def mirrored(self, flip: torch.Tensor, words: torch.Tensor, axis: int = 0) -> Batch:
        """This batch with the rows of `flip` (B,) mirrored on `axis` (world and target negated
        there) and reading `words` (B, L), their words' mirror images (`mirror_table`); the
        other rows as they are. A label, and the words that spell it, names the same block."""
        sign = torch.where(flip, -1.0, 1.0)  # (B,)
        axes = torch.zeros(3)
        axes[axis] = 1.0
        scale = 1.0 - (1.0 - sign)[:, None] * axes  # (B, 3): -1 on the axis of a flipped row
        return replace(
            self,
            words=torch.where(flip[:, None], words, self.words),  # (B, L)
            world=self.world * scale[:, None, :],  # (B, N, 3)
            target=self.target * scale,  # (B, 3)
        )

    def stacked(self, other: Batch) -> Batch:
        """This batch's rows, then `other`'s (B + B', ...): the same instruction length and
        world size, both with labels (and spelled masks) or both without."""

        def cat(a: torch.Tensor | None, b: torch.Tensor | None) -> torch.Tensor | None:
            if (a is None) != (b is None):
                raise ValueError("one batch has block labels and the other has none")
            return None if a is None or b is None else torch.cat([a, b])

        return Batch(
            words=torch.cat([self.words, other.words]),  # (B + B', L)
            lengths=torch.cat([self.lengths, other.lengths]),
            world=torch.cat([self.world, other.world]),  # (B + B', N, 3)
            block_mask=torch.cat([self.block_mask, other.block_mask]),
            source=torch.cat([self.source, other.source]),
            target=torch.cat([self.target, other.target]),
            labels=cat(self.labels, other.labels),  # (B + B', N, K)
            spelled=cat(self.spelled, other.spelled),  # (B + B', N, L)
        )

    def to(self, device: torch.device | str) -> Batch:
        return Batch(
            words=self.words.to(device),
            lengths=self.lengths.to(device),
            world=self.world.to(device),
            block_mask=self.block_mask.to(device),
            source=self.source.to(device),
            target=self.target.to(device),
            labels=None if self.labels is None else self.labels.to(device),
            spelled=None if self.spelled is None else self.spelled.to(device),
        )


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
    labels: list[list[list[int]] | None] | None = None,
    spelled: list[list[list[int]] | None] | None = None,
) -> Batch:
    """Pad instructions and worlds of any size into one Batch; `labels`, per world, each
    block's label word ids (`Vocab.label_ids`) or None for a blank world; `spelled`, per world,
    the positions of the words that spell each block's label (`Vocab.spelled`) or None.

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
        labels=_label_tensor(labels, max_blocks),
        spelled=_spelled_tensor(spelled, max_blocks, max_len),
    )


def _label_tensor(labels: list[list[list[int]] | None] | None, blocks: int) -> torch.Tensor | None:
    """(B, N, K) long label word ids, PAD-padded, or None when no world has labels."""
    if labels is None or all(world is None for world in labels):
        return None
    width = max((len(ids) for world in labels if world for ids in world), default=1) or 1
    empty = [PAD] * width
    rows = [
        [ids + [PAD] * (width - len(ids)) for ids in world or []]
        + [empty] * (blocks - len(world or []))
        for world in labels
    ]  # plain lists, then one array: a split of 12,000 worlds in a fraction of a second
    return torch.from_numpy(np.asarray(rows, dtype=np.int64).reshape(len(labels), blocks, width))


def _spelled_tensor(
    spelled: list[list[list[int]] | None] | None, blocks: int, length: int
) -> torch.Tensor | None:
    """(B, N, L) bool: word t spells block i's label; None when no world has spellings."""
    if spelled is None or all(world is None for world in spelled):
        return None
    at = np.zeros((len(spelled), blocks, length), dtype=bool)
    index = [
        (row, block, t)
        for row, world in enumerate(spelled)
        for block, positions in enumerate(world or [])
        for t in positions
    ]  # plain tuples, then one assignment
    if index:
        at[tuple(np.asarray(index).T)] = True
    return torch.from_numpy(at)


def make_batch(examples: list[Example], vocab: Vocab) -> Batch:
    """The whole split as one padded Batch (done once; training indexes into it)."""
    tokens = [vocab.tokens(ex.instruction) for ex in examples]
    return collate(
        [ex.world for ex in examples],
        [vocab.ids(words) for words in tokens],
        [ex.source for ex in examples],
        [ex.target for ex in examples],
        [vocab.label_ids(ex.labels) for ex in examples],
        [vocab.spelled(words, ex.labels) for words, ex in zip(tokens, examples, strict=True)],
    )


def vocabulary_texts(examples: list[Example]) -> list[str]:
    """What a run's vocabulary is built from: the instructions, then the block labels of the
    labeled worlds (so a label the sentences never spell still has a word id)."""
    labels = {label for ex in examples if ex.labels for label in ex.labels}
    return [ex.instruction for ex in examples] + sorted(labels)


def length_bucketed_batches(
    lengths: torch.Tensor, batch_size: int, generator: torch.Generator, pool: int = 16
) -> list[torch.Tensor]:
    """Shuffled batches of similar instruction length (beyond the paper, for speed: a batch is
    cut to its longest instruction, so mixing lengths wastes LSTM and CNN work on padding).

    Examples are shuffled, taken `pool` batches at a time, sorted by length inside the pool, cut
    into batches, and the batches shuffled again.
    """
    order = torch.randperm(len(lengths), generator=generator)
    batches = []
    for chunk in order.split(batch_size * pool):
        chunk = chunk[torch.argsort(lengths[chunk], stable=True)]
        batches += list(chunk.split(batch_size))
    return [batches[i] for i in torch.randperm(len(batches), generator=generator)]


def epoch_rows(
    data: Batch,
    labeled_per_epoch: int,
    generator: torch.Generator,
    templated: torch.Tensor | None = None,
    templated_share: float = 1.0,
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """The rows one training epoch takes and the keys its batches are bucketed by (beyond the
    paper).

    Blank data: every row, bucketed by instruction length (None: all rows, as the paper's
    configs train). With labeled worlds: every blank row and `labeled_per_epoch` labeled rows
    drawn afresh each epoch (0: all of them), so the 2,500 blank sentences are not drowned by
    the 11,900 labeled ones and an epoch stays short; the keys put the two kinds in separate
    batches, so a blank batch runs on its 10 blocks, not the labeled worlds' 20.

    `templated` (B,) bool marks the templated rows (`train.synthetic`); with `templated_share`
    below 1, that share of them is drawn afresh each epoch (after the labeled draw) and the
    others sit the epoch out: a larger pool of templated sentences, no longer epochs, and the
    crowd's sentences a larger part of each. At 1 nothing is drawn, so the random stream and
    the rows are as before.
    """
    every = torch.arange(len(data))
    labeled = None if data.labels is None else (data.labels[..., 0] != PAD).any(-1)  # (B,)
    rows = None if labeled is None else every
    if labeled is not None and 0 < labeled_per_epoch < int(labeled.sum()):
        drawn = every[labeled][torch.randperm(int(labeled.sum()), generator=generator)]
        rows = torch.cat([every[~labeled], drawn[:labeled_per_epoch]]).sort().values
    if templated is not None and templated_share < 1.0:
        rows = every if rows is None else rows
        pool = templated[rows]  # (R,): which of the epoch's rows are templated
        count = int(pool.sum())
        kept = round(templated_share * count)
        drawn = rows[pool][torch.randperm(count, generator=generator)[:kept]]
        rows = torch.cat([rows[~pool], drawn]).sort().values
    if rows is None:
        return None, data.lengths
    if labeled is None:
        return rows, data.lengths[rows]
    return rows, data.lengths[rows] + labeled[rows] * LABELED_KEY


SYNTHETIC = "synthetic:"
"""The scene of a templated training example starts so (`augment.synthetic_examples`)."""

LABELED_KEY = 10_000
"""Added to a labeled row's length when bucketing: longer than any instruction, so a pool sorts
the two kinds apart."""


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


VERTICAL_PAIRS = [
    ("up", "down"),
    ("above", "below"),
    ("top", "bottom"),
    ("tops", "bottoms"),
    ("upper", "lower"),
    ("over", "under"),
    ("upward", "downward"),
    ("upwards", "downwards"),
    ("highest", "lowest"),
]
VERTICAL_MIRROR = {
    **dict(VERTICAL_PAIRS),
    **{b: a for a, b in VERTICAL_PAIRS},
    "higher": "lower",
    "atop": "beneath",
    "beneath": "above",
    "underneath": "above",
}
"""A labeled board's words for its two directions of z and their mirror images (beyond the paper,
`train.mirror_vertical`); compass words ("north", "southwest") are swapped by their prefix."""

KEEPS_UP = frozenset({"pick", "picks", "picked", "lift", "lifts", "line", "lines", "lined"})
"""Words after which "up" names no direction ("pick up", "lined up"): it stays as it is."""


def vertical_mirror_table(words: list[str]) -> tuple[list[int], list[bool]]:
    """For each vocabulary id, the id of its mirror image in z on a flat board seen from above
    (`VERTICAL_MIRROR`, north <-> south in compass words; itself when it has none, UNK when the
    mirror word is not in the vocabulary), and whether an "up" right after it is kept
    (`KEEPS_UP`). For the vertical mirror augmentation beyond the paper (`train.mirror_vertical`,
    `augment.VerticalMirror`)."""
    index = {w: i for i, w in enumerate(words)}
    compass = re.compile(r"^(north|south)(?=(east|west|ward|wards|ern|ernmost)?$)")
    swap = {"north": "south", "south": "north"}
    table = []
    for i, word in enumerate(words):
        mirrored = VERTICAL_MIRROR.get(word) or compass.sub(lambda m: swap[m.group(1)], word)
        table.append(i if mirrored == word else index.get(mirrored, UNK))
    return table, [word in KEEPS_UP for word in words]
