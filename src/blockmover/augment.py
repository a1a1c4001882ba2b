"""Training-set augmentation: the paper's noise, and beyond the paper mirroring and templated
sentences. Each draws from the run's one random stream (or, for the templated sentences, its
own seeded generator), so a run is reproducible from its seed.

Noise (docs/deviations.md): the local noise, N(0, 0.1 block) in x and z, moves every block
independently. The global noise, N(0, 1.0 block) in x and z, is one shift per instruction
added, as the paper says, "only to the continuous target position variable"
(`train.global_noise_on: target`); `world` instead shifts the blocks and the target together.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from blockmover.config import GlobalNoise, SyntheticGrammar, TrainConfig
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import PAD, SYNTHETIC, UNK, Batch, Example, vertical_mirror_table
from blockmover.grammar import GRAMMARS, build_probes

__all__ = ["VerticalMirror", "add_noise", "drop_words", "mirror_batch", "synthetic_examples"]


def add_noise(
    world: torch.Tensor, target: torch.Tensor, cfg: TrainConfig, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, N, 3), (B, 3) metres -> noised copies. Only x and z (the table plane) move."""
    plane = world.new_tensor([1.0, 0.0, 1.0])
    local = torch.randn(world.shape, generator=generator) * cfg.local_noise * BLOCK_LENGTH
    world = world + local * plane
    shift = torch.randn(target.shape, generator=generator) * cfg.global_noise * BLOCK_LENGTH * plane
    if cfg.global_noise_on == GlobalNoise.TARGET:
        target = target + shift
    elif cfg.global_noise_on == GlobalNoise.WORLD:
        world, target = world + shift[:, None, :], target + shift
    return world, target  # GlobalNoise.NONE: the shift is drawn all the same (one random stream)


def mirror_batch(
    batch: Batch, mirror_ids: torch.Tensor, p: float, generator: torch.Generator
) -> Batch:
    """Beyond the paper: each example, with probability p, mirrored in x (x -> -x, world and
    target) with its left/right and east/west words swapped (`data.mirror_table`). The data's
    "left" is the image's -x, so this preserves the labels; a z mirror would not ("top", "in
    front of" name the image's +z and the stack's top alike)."""
    flip = torch.rand(len(batch), generator=generator) < p  # (B,)
    return batch.mirrored(flip, mirror_ids[batch.words], axis=0)


def drop_words(batch: Batch, p: float, generator: torch.Generator) -> Batch:
    """Beyond the paper (`train.word_dropout`): each word of each sentence, with probability
    p, read as the unknown word (word dropout, Iyyer et al. 2015). With every train word in the
    vocabulary the unknown word's embedding is otherwise never trained, and a word the model
    never saw ("please", "supporting") reads as that untrained vector. A block's label stays
    spelled where the sentence spelled it (`Batch.spelled`)."""
    drop = (torch.rand(batch.words.shape, generator=generator) < p) & batch.word_mask  # (B, L)
    return dataclasses.replace(batch, words=batch.words.masked_fill(drop, UNK))


@dataclasses.dataclass(frozen=True)
class VerticalMirror:
    """Beyond the paper (`train.mirror_vertical`): a labeled example mirrored in z (z -> -z,
    world and target) with its vertical words swapped (`data.vertical_mirror_table`: "top" <->
    "bottom", "north" <-> "south"; an "up" after a word of `data.KEEPS_UP`, as in "pick up",
    stays).

    A labeled board is flat and seen from above, so one direction of z is its "top", "above"
    and "north" alike, and the mirrored example is another true one. Blank examples are never
    flipped: there "top" is also a stack's top."""

    mirror_ids: torch.Tensor  # (V,): each word's mirror image
    keeps_up: torch.Tensor  # (V,) bool: an "up" right after this word names no direction
    up_id: int  # -1 when the vocabulary has no "up"

    @classmethod
    def of(cls, words: list[str]) -> VerticalMirror:
        """The tables of a vocabulary's words."""
        table, keeps = vertical_mirror_table(words)
        up_id = words.index("up") if "up" in words else -1
        return cls(torch.tensor(table), torch.tensor(keeps), up_id)

    def __call__(self, batch: Batch, p: float, generator: torch.Generator) -> Batch:
        """Each labeled example of `batch`, with probability p, mirrored. One number is drawn per
        example whatever the batch holds, so the random stream does not depend on its rows."""
        flip = torch.rand(len(batch), generator=generator) < p  # (B,)
        if batch.labels is None:
            return batch
        flip &= (batch.labels[..., 0] != PAD).any(-1)  # (B,): labeled rows only
        words = batch.words
        previous = torch.cat([torch.full_like(words[:, :1], PAD), words[:, :-1]], dim=1)  # (B, L)
        kept = (words == self.up_id) & self.keeps_up[previous]  # (B, L): "pick up", "lined up"
        mirrored = torch.where(kept, words, self.mirror_ids[words])  # (B, L)
        return batch.mirrored(flip, mirrored, axis=2)


def synthetic_examples(
    examples: list[Example],
    per_world: int,
    seed: int = 0,
    grammar: SyntheticGrammar = SyntheticGrammar.BASE,
    core: float = 0.0,
    first_note: int = 100,
) -> list[Example]:
    """Templated training examples (beyond the paper): `per_world` probes of `grammar` with drawn
    phrasings in each distinct start state of `examples` (train worlds only), as data.Example;
    a `core` share of each world's drawn from the extended grammar's kinds (`build_probes`).
    Their notes count from `first_note`, so that a second set's are not the first's."""
    worlds, seen = [], set()
    for ex in examples:
        if (ex.scene, ex.start) not in seen:
            seen.add((ex.scene, ex.start))
            worlds.append((ex.scene, ex.start, ex.world))
    probes = build_probes({"train": worlds}, per_world, seed, False, GRAMMARS[grammar], core)
    return [
        Example(
            f"{SYNTHETIC}{p.scene}",
            p.start,
            first_note + i,
            p.instruction,
            np.asarray(p.world),
            p.source,
            np.asarray(p.target),
        )
        for i, p in enumerate(probes)
    ]
