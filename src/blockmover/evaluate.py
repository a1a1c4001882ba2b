"""Score runs (or their ensemble) on a split; write predictions (section "Metrics").

`evaluate_runs` is what `blockmover evaluate` prints; `write_predictions` is `blockmover predict
--split`. Both read only the run folders and the data.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from blockmover.data import Batch, Example, make_batch, split_examples
from blockmover.features import gold_references
from blockmover.files import write_output
from blockmover.metrics import example_errors, summarize
from blockmover.predict import (
    Prediction,
    RunError,
    TrainedModel,
    load_run,
    predict,
    shipped_run,
)


def load_runs(
    run_dirs: Sequence[str | Path], device: str | torch.device = "cpu"
) -> list[TrainedModel]:
    """Several run folders as ensemble members; they must share one vocabulary. None given means
    the shipped `best` weights (`predict.shipped_run`)."""
    members = [load_run(d, device) for d in (run_dirs or [shipped_run()])]
    for m in members[1:]:
        if m.vocab.words != members[0].vocab.words:
            raise RunError(
                f"{m.run_dir} and {members[0].run_dir} have different vocabularies; an ensemble needs one"
            )
    return members


@dataclass
class SplitResult:
    examples: list[Example]
    prediction: Prediction
    errors: dict[str, np.ndarray]
    metrics: dict[str, float | None]  # the five of the paper, then reference_acc and reference_n


def evaluate_members(
    members: list[TrainedModel], split: str, data_dir=None, combine: str = "mean"
) -> SplitResult:
    """Predict a whole split with one model or an ensemble and score it.

    `combine` is how an ensemble joins its members' targets (`predict.predict`).
    """
    examples = split_examples(split, [m.config for m in members], data_dir)
    batch = make_batch(examples, members[0].vocab)
    prediction = predict(members, batch, combine=combine)
    errors = example_errors(
        np.stack([ex.world for ex in examples]),
        np.array([ex.source for ex in examples]),
        prediction.source,
        np.stack([ex.target for ex in examples]),
        prediction.target.astype(np.float64),
    )
    metrics = {**summarize(errors), **reference_accuracy(batch, prediction)}
    return SplitResult(examples, prediction, errors, metrics)


def reference_accuracy(batch: Batch, prediction: Prediction) -> dict[str, float | None]:
    """`reference_acc`: how often the most probable reference is a gold reference (a block the
    target touches, `features.gold_references`), over the `reference_n` instructions that have
    one. A diagnostic beyond the paper: the reference is where the target goes wrong."""
    gold = gold_references(batch.world, batch.target, batch.source, batch.block_mask)  # (B, N)
    has = gold.any(-1)  # (B,)
    chosen = torch.as_tensor(prediction.reference, dtype=torch.long)  # (B,)
    right = gold[torch.arange(len(chosen)), chosen] & has  # (B,)
    count = int(has.sum())
    return {
        "reference_acc": float(right.sum()) / count if count else None,
        "reference_n": count,
    }


def prediction_rows(result: SplitResult) -> list[dict]:
    """One JSON-ready dict per instruction (DESIGN.md "Interfaces"), plus its errors."""
    rows = []
    pred = result.prediction
    for i, ex in enumerate(result.examples):
        rows.append(
            {
                "scene": ex.scene,
                "start": ex.start,
                "note": ex.note,
                "source": int(pred.source[i]),
                "target": [float(v) for v in pred.target[i]],
                "reference": int(pred.reference[i]),
                "source_prob": float(pred.source_probs[i, pred.source[i]]),
                "offset": [float(v) for v in pred.offset[i]],
                "true_source": ex.source,
                "true_target": [float(v) for v in ex.target],
                "source_correct": bool(result.errors["source_correct"][i]),
                "source_error": float(result.errors["source_error"][i]),
                "target_error": float(result.errors["target_error"][i]),
                "instruction": ex.instruction,
            }
        )
    return rows


def write_jsonl(path: str | Path, rows: list[dict]) -> None:
    """One JSON object a line, written whole or not at all (`files.write_output`; `-` is
    standard output)."""
    write_output(path, "".join(json.dumps(r) + "\n" for r in rows))
