"""The rows of Tan & Bansal (2018) Tables 1 (dev) and 2 (test), each with its published numbers.

A row names its label, the configs whose runs make it and how (mean over seeds, or their
ensemble), the metrics it reports and the paper's numbers: source accuracy as a fraction,
distances in block lengths, None where the paper gives no number. Table 2 opens with docs/design.md's
floors (`blockmover.floors`), which no run makes. Each table ends with the "beyond the paper" rows
of our `best` config: Table 1 its dev row, Table 2 its seeds and its 8-ensemble, whose
targets are the members' mean (fixed in advance, not chosen on dev).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from blockmover.constants import METRIC_COLUMNS

SOURCE_COLUMNS = METRIC_COLUMNS[:3]
TARGET_COLUMNS = METRIC_COLUMNS[3:]


def _paper(acc, src_median, src_mean, tgt_median, tgt_mean) -> dict[str, float | None]:
    values = (None if acc is None else acc / 100, src_median, src_mean, tgt_median, tgt_mean)
    return dict(zip(METRIC_COLUMNS, values, strict=True))


_NONE = _paper(None, None, None, None, None)
BEYOND = "Beyond the paper: "
"""The label prefix of the rows that are ours (docs/best.md), made only when
`reproduce --configs` names their configs; the paper has no number for them."""


@dataclass(frozen=True)
class Row:
    """One row of a table and the paper's numbers for it."""

    label: str
    key: str  # the row's name in results.json; `<config>-ensemble` for an ensemble of one config
    configs: tuple[str, ...]  # the configs whose runs make it; () for a floor
    paper: dict[str, float | None] = field(default_factory=lambda: dict(_NONE))
    ensemble: bool = False
    columns: tuple[str, ...] = METRIC_COLUMNS
    headline: bool = False  # gets a bootstrap interval
    combine: str | None = None  # an ensemble's fixed target combination; None: chosen on dev


TABLE1: tuple[Row, ...] = (
    Row("Position Features Only", "position-only", ("position-only",), _paper(50.0, 0.0, 2.47, 3.03, 3.41)),
    Row("Last Hidden State Attention", "last-hidden", ("last-hidden",), _paper(47.9, 2.28, 2.88, 3.15, 3.48)),
    Row("Dual Attention", "dual", ("dual",), _paper(51.4, 0.0, 2.47, 3.03, 3.32)),
    Row("Annealed Sampling Loss", "sampling", ("sampling",), _paper(51.3, 0.0, 2.56, 3.29, 3.46)),
    Row("Non-Joint Training for Source", "non-joint-source", ("non-joint",), _paper(51.3, 0.0, 2.53, None, None), columns=SOURCE_COLUMNS),
    Row("Non-Joint Training for Target", "non-joint-target", ("non-joint",), _paper(None, None, None, 3.28, 3.46), columns=TARGET_COLUMNS),
    Row("Full Model (Expectation)", "full", ("full",), _paper(52.2, 0.0, 2.44, 2.91, 3.23)),
    Row("Expectation Model w/ Ensemble", "full-ensemble", ("full",), _paper(54.1, 0.0, 2.35, 2.85, 3.14), ensemble=True),
    Row("Sampling Model w/ Ensemble", "sampling-ensemble", ("sampling",), _paper(52.8, 0.0, 2.41, 3.09, 3.25), ensemble=True),
    Row("Vanilla sampling (footnote)", "sampling-vanilla", ("sampling-vanilla",), _paper(None, None, None, 3.57, 3.82), columns=TARGET_COLUMNS),
    Row(BEYOND + "`best`", "best", ("best",)),
)  # fmt: skip

TABLE2: tuple[Row, ...] = (
    Row("Board centre (0, 0.1, 0) as target (floor)", "board-centre", (), _paper(None, None, None, 4.08, 4.06)),
    Row("Random source block (floor)", "random-source", ()),
    Row("End-to-End FFN (Bisk et al. 2016; our re-implementation)", "bisk-ffn", ("bisk-ffn",), _paper(9.0, 3.45, 3.52, 3.60, 3.94)),
    Row("End-to-End RNN (Bisk et al. 2016; our re-implementation)", "bisk-rnn", ("bisk-rnn",), _paper(10.0, 3.29, 3.47, 3.60, 3.70)),
    Row("Our Expectation Model", "full", ("full",), _paper(56.1, 0.00, 2.21, 2.78, 3.07), headline=True),
    Row("Our Sampling Model", "sampling", ("sampling",), _paper(56.3, 0.00, 2.18, 3.12, 3.18), headline=True),
    Row("Our Expectation Model w/ Ensemble", "full-ensemble", ("full",), _paper(56.6, 0.00, 2.12, 2.65, 2.91), ensemble=True, headline=True),
    Row("Our Sampling Model w/ Ensemble", "sampling-ensemble", ("sampling",), _paper(56.8, 0.00, 2.11, 2.71, 2.90), ensemble=True, headline=True),
    Row("CNN + Dual Attention Ensembles", "cnn-dual-ensemble", ("full", "dual"), _paper(57.7, None, None, None, None), ensemble=True, headline=True),
    Row(BEYOND + "`best`", "best", ("best",), headline=True),
    Row(BEYOND + "`best` w/ Ensemble (mean)", "best-ensemble", ("best",), ensemble=True, headline=True, combine="mean"),
)  # fmt: skip

TABLES = {"dev": (1, TABLE1), "test": (2, TABLE2)}
"""Split -> (the table's number, its rows)."""


def published(key: str, split: str) -> dict[str, float | None] | None:
    """The paper's numbers for a row key (e.g. `full`, `full-ensemble`) on a split, if any."""
    rows = TABLES[split][1] if split in TABLES else ()
    row = next((r for r in rows if r.key == key), None)
    return None if row is None or row.paper == _NONE else row.paper
