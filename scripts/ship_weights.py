"""Copy a trained `best` run's weights into the package, with their dev metrics recorded.

    python scripts/ship_weights.py RUNS/best-0

The run must hold the shipped `best` config (its name aside: a run trained with the same
settings through `--set` qualifies; the threads setting does not change the numbers). The
weights go to src/blockmover/weights/best/best.safetensors; their metadata carries the config,
vocabulary, chosen epoch, the run's provenance and the dev metrics they score, which a test
checks on every CI run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from blockmover.checkpoint import load_weights, save_weights
from blockmover.config import config_to_dict, load_config
from blockmover.evaluate import evaluate_members
from blockmover.predict import BEST, load_run

DEST = Path(__file__).resolve().parents[1] / "src" / "blockmover" / "weights" / "best" / BEST


def _comparable(values: dict) -> dict:
    return {**values, "name": None, "seed": None, "train": {**values["train"], "threads": None}}


def main(run_dir: str) -> None:
    run = load_run(run_dir)
    expected = load_config("best")
    saved = config_to_dict(run.config)
    if _comparable(saved) != _comparable(config_to_dict(expected)):
        raise SystemExit(f"{run_dir} was not trained with the `best` config")
    config = {**saved, "name": "best"}
    state, meta = load_weights(Path(run_dir) / BEST)
    provenance_path = Path(run_dir) / "provenance.json"
    provenance = json.loads(provenance_path.read_text()) if provenance_path.exists() else {}
    dev = evaluate_members([run], "dev").metrics

    class _State:
        def state_dict(self) -> dict:
            return state

    DEST.parent.mkdir(parents=True, exist_ok=True)
    save_weights(
        DEST,
        _State(),
        {
            "config": config,
            "vocab": meta["vocab"],
            "epoch": meta.get("epoch", -1),
            "dev_metrics": dev,
            "provenance": {**provenance, "run": Path(run_dir).name},
        },
    )
    print(f"wrote {DEST} ({DEST.stat().st_size / 1e6:.1f} MB); dev {json.dumps(dev)}")


if __name__ == "__main__":
    main(*sys.argv[1:])
