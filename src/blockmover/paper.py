"""The published numbers: Tan & Bansal (2018) Tables 1 (dev) and 2 (test), and DESIGN.md's floors.

Each row: source accuracy (fraction), source median, source mean, target median, target mean,
in block lengths; None where the paper gives no number.
"""

from __future__ import annotations

Row = dict[str, float | None]


def _row(acc, src_median, src_mean, tgt_median, tgt_mean) -> Row:
    return {
        "source_acc": None if acc is None else acc / 100,
        "source_median": src_median,
        "source_mean": src_mean,
        "target_median": tgt_median,
        "target_mean": tgt_mean,
    }


TABLE1_DEV: dict[str, Row] = {
    "position-only": _row(50.0, 0.0, 2.47, 3.03, 3.41),
    "last-hidden": _row(47.9, 2.28, 2.88, 3.15, 3.48),
    "dual": _row(51.4, 0.0, 2.47, 3.03, 3.32),
    "sampling": _row(51.3, 0.0, 2.56, 3.29, 3.46),
    "non-joint-source": _row(51.3, 0.0, 2.53, None, None),
    "non-joint-target": _row(None, None, None, 3.28, 3.46),
    "full": _row(52.2, 0.0, 2.44, 2.91, 3.23),
    "full-ensemble": _row(54.1, 0.0, 2.35, 2.85, 3.14),
    "sampling-ensemble": _row(52.8, 0.0, 2.41, 3.09, 3.25),
    "sampling-vanilla": _row(None, None, None, 3.57, 3.82),  # the footnote
}

TABLE2_TEST: dict[str, Row] = {
    "board-centre": _row(None, None, None, 4.08, 4.06),
    "bisk-ffn": _row(9.0, 3.45, 3.52, 3.60, 3.94),
    "bisk-rnn": _row(10.0, 3.29, 3.47, 3.60, 3.70),
    "full": _row(56.1, 0.00, 2.21, 2.78, 3.07),
    "sampling": _row(56.3, 0.00, 2.18, 3.12, 3.18),
    "full-ensemble": _row(56.6, 0.00, 2.12, 2.65, 2.91),
    "sampling-ensemble": _row(56.8, 0.00, 2.11, 2.71, 2.90),
    "cnn-dual-ensemble": _row(57.7, None, None, None, None),
}


def published(config_name: str, split: str) -> Row | None:
    """The paper's row for a config on a split, if it has one."""
    table = TABLE1_DEV if split == "dev" else TABLE2_TEST if split == "test" else {}
    return table.get(config_name)
