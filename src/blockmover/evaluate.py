"""Score runs (or their ensemble) on a split; write predictions (section "Metrics").

`evaluate_members` scores what `blockmover evaluate` prints; `prediction_rows` and `write_jsonl`
make `blockmover predict --split`'s file. Both read only the run folders and the data.

The paper's five metrics are on the raw target. Beside them, the placed target
(`blockmover.placement`): `placed_target_mean` and `placed_target_median`, its distance to the
true target in block lengths, and how often each can be occupied (`target_occupiable`,
`placed_target_occupiable`: `placement.occupiable`, in the start world without the predicted
source).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from blockmover.constants import BLOCK_LENGTH, LABELED_TABLE_Y, TABLE_Y
from blockmover.data import Batch, Example, make_batch, split_examples
from blockmover.features import gold_references
from blockmover.files import write_output
from blockmover.metrics import example_errors, summarize
from blockmover.placement import occupiable, without_source
from blockmover.predict import (
    Prediction,
    RunError,
    TrainedModel,
    load_run,
    mirror_average_choice,
    predict,
    read_both_ways,
    shipped_runs,
)


def load_runs(
    run_dirs: Sequence[str | Path],
    device: str | torch.device = "cpu",
    dataset: str = "blank",
    mirror_average: str | None = None,
) -> list[TrainedModel]:
    """Several run folders as ensemble members; they must share one vocabulary. None given means
    the weights shipped for `dataset`'s worlds (`predict.shipped_runs`: one run, or several as an
    ensemble). `mirror_average` (`none`, `every` or `sides`) reads every member's worlds that
    way (`model.mirror_average`; None: each run's own)."""
    choice = mirror_average_choice(mirror_average)  # checked before any weights are read
    members = [
        read_both_ways(load_run(d, device), choice) for d in (run_dirs or shipped_runs(dataset))
    ]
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
    metrics: dict[str, float | None]  # the five of the paper, then the placed target's
    # (`placed_metrics`), reference_acc and reference_n


def evaluate_members(
    members: list[TrainedModel],
    split: str,
    data_dir=None,
    combine: str = "mean",
    dataset: str = "blank",
    readout: str | None = None,
) -> SplitResult:
    """Predict a whole split of `dataset` (blank or labeled) with one model or an ensemble and
    score it.

    `combine` is how an ensemble joins its members' targets, `readout` how each member's target
    is read (None: its run's own; `predict.predict`).
    """
    examples = split_examples(split, [m.config for m in members], data_dir, dataset)
    batch = make_batch(examples, members[0].vocab)
    table_y = LABELED_TABLE_Y if dataset == "labeled" else TABLE_Y
    prediction = predict(members, batch, combine=combine, readout=readout, table_y=table_y)
    errors = example_errors(
        padded_worlds(examples),
        np.array([ex.source for ex in examples]),
        prediction.source,
        np.stack([ex.target for ex in examples]),
        prediction.target.astype(np.float64),
    )
    true_target = np.stack([ex.target for ex in examples])  # (E, 3)
    placed_gap = prediction.placed_target - true_target  # (E, 3)
    errors["placed_target_error"] = np.linalg.norm(placed_gap, axis=-1) / BLOCK_LENGTH
    metrics = {
        **summarize(errors),
        **placed_metrics(batch, prediction, errors["placed_target_error"], table_y),
        **reference_accuracy(batch, prediction),
    }
    return SplitResult(examples, prediction, errors, metrics)


def padded_worlds(examples: list[Example]) -> np.ndarray:
    """(B, N, 3) metres: the examples' worlds, zero-padded to the largest (labeled worlds hold
    8 to 20 blocks; a prediction never picks a padded block)."""
    sizes = {len(ex.world) for ex in examples}
    if len(sizes) == 1:
        return np.stack([ex.world for ex in examples])
    worlds = np.zeros((len(examples), max(sizes), 3))
    for row, ex in enumerate(examples):  # one copy a world, once per split
        worlds[row, : len(ex.world)] = ex.world
    return worlds


def placed_metrics(
    batch: Batch, prediction: Prediction, placed_error: np.ndarray, table_y: float = TABLE_Y
) -> dict[str, float]:
    """The placed target's mean and median distance to the true one (block lengths), and the
    fraction of raw and of placed targets a block can occupy (`placement.occupiable`, in the
    start world without the predicted source)."""
    world = batch.world.numpy().astype(np.float64)  # (E, N, 3)
    blocks = without_source(batch.block_mask.numpy(), prediction.source)  # (E, N)
    raw = occupiable(world, blocks, prediction.target.astype(np.float64), table_y)
    placed = occupiable(world, blocks, prediction.placed_target, table_y)
    return {
        "placed_target_mean": float(np.mean(placed_error)),
        "placed_target_median": float(np.median(placed_error)),
        "target_occupiable": float(np.mean(raw)),
        "placed_target_occupiable": float(np.mean(placed)),
    }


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
    """One JSON-ready dict per instruction (docs/design.md, "Interfaces"), plus its errors."""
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
                "placed_target": [float(v) for v in pred.placed_target[i]],
                "reference": int(pred.reference[i]),
                "source_prob": float(pred.source_probs[i, pred.source[i]]),
                "offset": [float(v) for v in pred.offset[i]],
                "true_source": ex.source,
                "true_target": [float(v) for v in ex.target],
                "source_correct": bool(result.errors["source_correct"][i]),
                "source_error": float(result.errors["source_error"][i]),
                "target_error": float(result.errors["target_error"][i]),
                "placed_target_error": float(result.errors["placed_target_error"][i]),
                "instruction": ex.instruction,
            }
        )
    return rows


def write_jsonl(path: str | Path, rows: list[dict]) -> None:
    """One JSON object a line, written whole or not at all (`files.write_output`; `-` is
    standard output)."""
    write_output(path, "".join(json.dumps(r) + "\n" for r in rows))
