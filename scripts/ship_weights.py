"""Copy a trained run's weights into the package, with their dev metrics recorded.

    python scripts/ship_weights.py RUNS/best-0             # the `best` weights
    python scripts/ship_weights.py RUNS/labeled-0 labeled  # the weights for labeled worlds

The run must hold the shipped config of that name (`best` by default; the names of
`predict.SHIPPED_WEIGHTS`), its name aside: a run trained with the same settings through `--set`
qualifies; its thread count may be any, though a run at another count rounds differently and is
another run. The weights go to src/blockmover/weights/NAME/best.safetensors; their metadata
carries the config, vocabulary, chosen epoch, the run's provenance and the dev metrics they score
(on labeled dev for a run of `train.data: labeled`), which a test checks on every CI run. The file is written whole or not at all (`files.write_file`): a full
or read-only disk is one `error:` line and leaves the shipped file as it was.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from blockmover.checkpoint import load_weights, save_weights
from blockmover.config import TrainData, config_from_dict, config_to_dict, load_config
from blockmover.data import TRAIN_DATASETS
from blockmover.errors import BlockmoverError
from blockmover.evaluate import evaluate_members
from blockmover.predict import BEST, SHIPPED_WEIGHTS, load_run

WEIGHTS = Path(__file__).resolve().parents[1] / "src" / "blockmover" / "weights"
# Settings of the experiment tree that trained the shipped run, absent from the package because
# they were off (their value here) and not kept: dropped from the metadata when at that value.
RETIRED = {("train", "ema"): 0.0}


def _comparable(values: dict) -> dict:
    return {**values, "name": None, "seed": None, "train": {**values["train"], "threads": None}}


class _Weights:
    def __init__(self, state: dict[str, Any]) -> None:
        self.state = state

    def state_dict(self) -> dict[str, Any]:
        return self.state


def main(run_dir: str, name: str = "best") -> None:
    if name not in SHIPPED_WEIGHTS.values():
        raise SystemExit(f"ship as one of {', '.join(SHIPPED_WEIGHTS.values())}, not {name!r}")
    dest = WEIGHTS / name / BEST
    state, meta = load_weights(Path(run_dir) / BEST)
    config = meta["config"]
    for (section, key), off in RETIRED.items():
        if config[section].get(key, off) != off:
            raise SystemExit(f"{run_dir} used {section}.{key}={config[section][key]}")
        config[section].pop(key, None)
    config = {**config_to_dict(config_from_dict(config)), "name": name}
    if _comparable(config) != _comparable(config_to_dict(load_config(name))):
        raise SystemExit(f"{run_dir} was not trained with the `{name}` config")
    provenance_path = Path(run_dir) / "provenance.json"
    provenance = json.loads(provenance_path.read_text()) if provenance_path.exists() else {}
    shipped = {
        "config": config,
        "vocab": meta["vocab"],
        "epoch": meta.get("epoch", -1),
        "provenance": {**provenance, "run": Path(run_dir).name},
    }
    dataset = TRAIN_DATASETS[TrainData(config["train"]["data"])][0]  # the one it selects on
    save_weights(dest, _Weights(state), shipped)
    dev = evaluate_members([load_run(dest.parent)], "dev", dataset=dataset).metrics
    save_weights(dest, _Weights(state), {**shipped, "dev_metrics": dev})
    print(f"wrote {dest} ({dest.stat().st_size / 1e6:.1f} MB); {dataset} dev {json.dumps(dev)}")


if __name__ == "__main__":
    try:  # a refused write or a bad run folder: one line, no traceback
        main(*sys.argv[1:])
    except BlockmoverError as err:
        raise SystemExit(f"error: {err}") from None
