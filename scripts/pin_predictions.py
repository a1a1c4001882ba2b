"""Write `tests/data/shipped-predictions-543c770.npz`: the pinned weights' predictions by the
code before the prediction speed work (commit 543c770), which
`tests/test_prediction_rounding.py` holds every later prediction path to. The pinned weights are
`best` v6's (`tests/data/best-v6/`); weights that code cannot read (per-axis references) are
refused.

Run it with that commit's package first on the path:

    git worktree add /tmp/w543 543c770
    PYTHONPATH=/tmp/w543/src python scripts/pin_predictions.py tests/data/best-v6/best.safetensors

The weights are copied into that tree with the config keys it predates dropped (or, for the
templated-sentence grammar, set to one it knows): they train, never predict.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
from safetensors import safe_open
from safetensors.torch import save_file

import blockmover
from blockmover.constants import LABELED_TABLE_Y, TABLE_Y

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "shipped-predictions-543c770.npz"
NEWER_TRAIN_KEYS = {"train": ("synthetic_core",), "loss": ("target_distance",)}  # dropped
# dropped when at the value the old code has
NEWER_MODEL_KEYS = {"label_spelling": "exact", "axis_references": False}


def _old_weights(source: Path, target: Path) -> None:
    with safe_open(str(source), "pt") as f:
        metadata = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    config = json.loads(metadata["config"])
    for section, keys in NEWER_TRAIN_KEYS.items():
        for key in keys:
            config[section].pop(key, None)
    config["train"]["synthetic_grammar"] = "extended"  # training only
    for key, old in NEWER_MODEL_KEYS.items():
        if config["model"].pop(key, old) != old:
            raise SystemExit(f"model.{key} is not {old!r}: the old code cannot predict with it")
    save_file(tensors, str(target), {**metadata, "config": json.dumps(config)})


def main(weights: Path) -> None:
    tree = Path(blockmover.__file__).parent
    if tree == Path(__file__).resolve().parents[1] / "src" / "blockmover":
        raise SystemExit("put 543c770's src first on PYTHONPATH (see the docstring)")
    shipped = tree / "weights" / "best" / "best.safetensors"
    shutil.copy(shipped, shipped.with_suffix(".orig"))
    _old_weights(weights, shipped)
    from blockmover.data import load_split, make_batch
    from blockmover.evaluate import load_runs
    from blockmover.predict import predict

    runs = load_runs([])
    arrays: dict[str, np.ndarray] = {}
    for dataset, split in (("blank", "dev"), ("blank", "test"), ("labeled", "dev")):
        batch = make_batch(load_split(split, dataset=dataset), runs[0].vocab)
        table_y = LABELED_TABLE_Y if dataset == "labeled" else TABLE_Y
        found = predict(runs, batch, table_y=table_y)
        arrays[f"{dataset}-{split}-source"] = np.asarray(found.source, dtype=np.int16)
        arrays[f"{dataset}-{split}-target"] = np.asarray(found.target)
    np.savez_compressed(OUT, **arrays)  # type: ignore[arg-type]  # numpy stubs: names as allow_pickle
    print(f"wrote {OUT} from {tree}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
