"""The one home of the data's physical constants, the world limits and the metrics' order and format.

Every other module (the Python API, the server, the page via `/api/health`, the pictures, the
tables and the CLI) reads these names instead of restating the numbers.
"""

from __future__ import annotations

BLOCK_LENGTH = 0.1524
"""Metres: the side of a block (the data's `side_length`); every distance metric is in these."""

TABLE_Y = BLOCK_LENGTH / 2
"""Metres: the height y of a block standing on the table (0.0762; +BLOCK_LENGTH per level)."""

LABELED_TABLE_Y = 0.1
"""Metres: the height y of a block of the labeled data (digits, logos) on its table."""

LABELED_GRID = 1 / 6
"""Metres: the lattice the labeled data's targets lie on. Every single-block move of its train and
dev files ends with x and z a multiple of this (the finished digit or logo stands on it; the
blocks not yet moved stand anywhere). The `grid` read-out snaps to it."""

BOARD_HALF_EXTENT = 1.0
"""Metres, centre to edge: the board is |x|, |z| <= this (block centres in the data stay within
0.80). The corner and edge features use it (`model.board_half_extent`), and so do the pictures."""

MAX_BLOCKS = 20
"""The most blocks a world may hold (the data has 10; the Bisk et al. baselines' slots are 20)."""

WORLD_LIMITS: dict[str, tuple[float, float]] = {"x": (-3.0, 3.0), "y": (0.0, 3.0), "z": (-3.0, 3.0)}
"""Metres, (lowest, highest) per axis: what the world check accepts, |x| <= 3, 0 <= y <= 3,
|z| <= 3."""

METRIC_COLUMNS = ("source_acc", "source_median", "source_mean", "target_median", "target_mean")
"""The paper's five metrics in the order of its tables."""


def format_metric(metric: str, value: float | None, std: float | None = None) -> str:
    """One cell: accuracy as a percentage with one decimal, distances in block lengths with two;
    `std` (same unit) adds ' ± std'. None is an empty cell."""
    if value is None:
        return ""
    if metric.endswith("_acc"):
        text = f"{100 * value:.1f}"
        return f"{text} ± {100 * std:.1f}%" if std is not None else f"{text}%"
    return f"{value:.2f} ± {std:.2f}" if std is not None else f"{value:.2f}"
