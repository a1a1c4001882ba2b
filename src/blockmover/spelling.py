"""Which words of a sentence spell a block's label, beyond exact matches (beyond the paper).

The crowd spells the labeled data's logos and digits many ways: "McDonald's" (two tokens,
"mcdonald" and "s"), "Heinekin", "Mercedez", "Starbuck", "block seven", "the six box". With
`model.label_spelling: loose`, a word spells a label token when

- it is the token itself (all that `exact`, the default, takes);
- it is a typo of it: both alphabetic, the word at least `MIN_TYPO_CHARS` long, the same first
  letter, and at most one edit apart (insertion, deletion, substitution or swap of neighbours;
  two for tokens of `LONG_TOKEN_CHARS` letters or more) -- "kind" is not "king";
- it is a number word (`NUMBER_WORDS`) for a digit label and reads as a name: right after a
  block noun and not before a measure ("block seven", "number six"; not "block 15 one space
  left") or between "the" and a block noun ("the six box"; not "the two blocks"); "one block
  length" and "the one with the shell" name nothing;
- it is a known other name (`ALIASES`: "coke" for coca cola).

The rules match a world's own labels, so labels a user gives ("UPS", "7", "fedex") are read the
same way, and a misspelling the training sentences never had still finds its block.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

from blockmover.config import LabelSpelling

MIN_TYPO_CHARS = 5
LONG_TOKEN_CHARS = 7

NUMBER_WORDS = {
    word: str(value)
    for value, word in enumerate(
        [
            "one",
            "two",
            "three",
            "four",
            "five",
            "six",
            "seven",
            "eight",
            "nine",
            "ten",
            "eleven",
            "twelve",
            "thirteen",
            "fourteen",
            "fifteen",
            "sixteen",
            "seventeen",
            "eighteen",
            "nineteen",
            "twenty",
        ],
        start=1,
    )
}
"""Cardinal number words and the digit label each names."""

BLOCK_NOUNS = frozenset({"block", "box", "cube", "tile", "square", "number", "piece"})
"""Words after which (or before which, behind "the") a number word is a block's name."""

MEASURES = frozenset(
    [
        "block",
        "blocks",
        "box",
        "boxes",
        "cube",
        "cubes",
        "tile",
        "tiles",
        "square",
        "squares",
        "space",
        "spaces",
        "length",
        "lengths",
        "unit",
        "units",
        "step",
        "steps",
        "row",
        "rows",
        "column",
        "columns",
        "inch",
        "inches",
        "times",
        "more",
    ]
)
"""Words after which a number word counts, not names: "move block 15 one space left"."""

ALIASES = {"coke": "coca", "hewlett": "hp", "packard": "hp"}
"""Other names of a logo, word -> the label token it stands for."""

NOT_TYPOS = frozenset({"shall", "shelf", "smell", "spell", "swell", "burner"})
"""English words one edit from a logo ("shell", "burger") that are not it."""


def edits(word: str, token: str) -> int:
    """Optimal-string-alignment distance (Levenshtein plus swaps of neighbouring letters)."""
    previous2: list[int] = []
    previous = list(range(len(token) + 1))
    for i, a in enumerate(word, start=1):
        current = [i] + [0] * len(token)
        for j, b in enumerate(token, start=1):
            current[j] = min(previous[j] + 1, current[j - 1] + 1, previous[j - 1] + (a != b))
            if i > 1 and j > 1 and a == token[j - 2] and word[i - 2] == b:
                current[j] = min(current[j], previous2[j - 2] + 1)
        previous2, previous = previous, current
    return previous[-1]


@functools.cache
def is_typo(word: str, token: str) -> bool:
    """Is `word` a misspelling of the label token `token` (see the module's rules)?"""
    if word == token or word in NOT_TYPOS or not (word.isalpha() and token.isalpha()):
        return False
    if len(word) < MIN_TYPO_CHARS or word[0] != token[0]:
        return False
    allowed = 2 if len(token) >= LONG_TOKEN_CHARS else 1
    return abs(len(word) - len(token)) <= allowed and edits(word, token) <= allowed


@functools.cache
def spelled_tokens(word: str, tokens: tuple[str, ...]) -> frozenset[str]:
    """The label tokens among `tokens` that `word` spells as it is, as an alias or as a typo
    (number words, which need their context, are `names_number`'s)."""
    return frozenset(t for t in tokens if word == t or ALIASES.get(word) == t or is_typo(word, t))


def names_number(tokens: list[str], position: int) -> str | None:
    """The digit label a number word at `position` names ("block seven" -> "7"), or None."""
    digit = NUMBER_WORDS.get(tokens[position])
    if digit is None:
        return None
    before = tokens[position - 1] if position > 0 else ""
    after = tokens[position + 1] if position + 1 < len(tokens) else ""
    if before in BLOCK_NOUNS:
        return digit if after not in MEASURES else None
    return digit if before == "the" and after in BLOCK_NOUNS else None


def _parts(labels: list[list[str]]) -> list[set[str]]:
    """Each label's words and numbers (punctuation spells nothing: "McDonald's" is "mcdonald"
    and "s")."""
    return [{part for part in label if part.isalnum()} for label in labels]


def exact_positions(tokens: list[str], labels: list[list[str]]) -> list[list[int]]:
    """For each block's label, given as its tokens, the positions of the words that are one of
    its words (`exact`: what the model's own id match finds, for words the vocabulary holds)."""
    return [[t for t, word in enumerate(tokens) if word in own] for own in _parts(labels)]


def loose_positions(tokens: list[str], labels: list[list[str]]) -> list[list[int]]:
    """For each block's label, given as its tokens ("burger king" -> two), the positions of the
    sentence words that spell one of its words or numbers by the module's rules."""
    parts = _parts(labels)
    every = tuple(sorted(set().union(*parts)))
    found: list[list[int]] = [[] for _ in labels]
    for position, word in enumerate(tokens):
        spelled = spelled_tokens(word, every)
        number = names_number(tokens, position)
        if number is not None:
            spelled = spelled | {number}
        if spelled:
            for block, own in enumerate(parts):
                if own & spelled:
                    found[block].append(position)
    return found


SPELLINGS: dict[LabelSpelling, Callable[[list[str], list[list[str]]], list[list[int]]]] = {
    LabelSpelling.EXACT: exact_positions,
    LabelSpelling.LOOSE: loose_positions,
}
"""`model.label_spelling` -> the words of a sentence that spell each block's label. `exact`
runs do not call theirs: the model matches word ids against label ids, the same positions."""
