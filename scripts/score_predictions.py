"""Score a predictions file from its rows alone: no model, no data files.

    python scripts/score_predictions.py preds.jsonl

`preds.jsonl` is what `blockmover predict --split S --output preds.jsonl` writes (docs/design.md,
"Interfaces"). Source accuracy compares each row's `source` with `true_source`; the target
distances are recomputed from `target` and `true_target` in block lengths (0.1524 world units), so
the numbers do not trust the file's own error fields (they are checked against them, though).
Prints one JSON object.
"""

from __future__ import annotations

import json
import math
import statistics
import sys

BLOCK_LENGTH = 0.1524  # blockmover.constants.BLOCK_LENGTH, repeated so this reads no package


def score(path: str) -> dict[str, float | int]:
    with open(path, encoding="utf-8") as lines:
        rows = [json.loads(line) for line in lines if line.strip()]
    if not rows:
        raise SystemExit(f"{path} holds no predictions")
    correct = [r["source"] == r["true_source"] for r in rows]
    distances = [math.dist(r["target"], r["true_target"]) / BLOCK_LENGTH for r in rows]
    for r, d in zip(rows, distances, strict=True):
        if "target_error" in r and abs(r["target_error"] - d) > 1e-4:
            raise SystemExit(f"{path}: a row's target_error {r['target_error']} is not {d}")
    return {
        "instructions": len(rows),
        "source_acc": sum(correct) / len(rows),
        "target_mean": statistics.fmean(distances),
        "target_median": statistics.median(distances),
    }


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    print(json.dumps(score(sys.argv[1])))
