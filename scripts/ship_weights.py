"""Copy trained runs' weights into the package, with their dev metrics recorded.

    python scripts/ship_weights.py RUNS/best-0 RUNS/best-1 RUNS/best-2   # `best`: three seeds as one model
    python scripts/ship_weights.py RUNS/labeled-0 --name labeled         # the weights for labeled worlds

Each run must hold the shipped config of that name (`best` by default; the names of
`predict.SHIPPED_WEIGHTS`), its name aside: a run trained with the same settings through `--set`
qualifies; its thread count may be any, though a run at another count rounds differently and is
another run. Several runs are one model, their ensemble (`predict.predict`); they must be of
different seeds. Each run's weights go to src/blockmover/weights/NAME/seed-S/best.safetensors,
and a member shipped before that is not among them is removed. Their metadata carries the config,
vocabulary, chosen epoch, the run's provenance, the dev metrics the shipped model scores (the
ensemble's; on labeled dev for a run of `train.data: labeled`), which a test checks on every CI
run, and the member's own (`member_dev_metrics`). Each file is written whole or not at all
(`files.write_file`): a full or read-only disk is one `error:` line and leaves that file as it
was.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from blockmover.checkpoint import load_weights, save_weights
from blockmover.config import TrainData, config_from_dict, config_to_dict, load_config
from blockmover.data import TRAIN_DATASETS
from blockmover.errors import BlockmoverError
from blockmover.evaluate import evaluate_members, load_runs
from blockmover.predict import BEST, SHIPPED_WEIGHTS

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


def _member(run_dir: Path, name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """A run's tensors and the metadata it ships with (checked against the config `name`)."""
    state, meta = load_weights(run_dir / BEST)
    config = meta["config"]
    for (section, key), off in RETIRED.items():
        if config[section].get(key, off) != off:
            raise SystemExit(f"{run_dir} used {section}.{key}={config[section][key]}")
        config[section].pop(key, None)
    config = {**config_to_dict(config_from_dict(config)), "name": name}
    if _comparable(config) != _comparable(config_to_dict(load_config(name))):
        raise SystemExit(f"{run_dir} was not trained with the `{name}` config")
    provenance_path = run_dir / "provenance.json"
    # A run folder's own; else the weights' (a member shipped before keeps its run's)
    provenance = (
        {**json.loads(provenance_path.read_text()), "run": run_dir.name}
        if provenance_path.exists()
        else {"run": run_dir.name, **meta.get("provenance", {})}
    )
    shipped = {
        "config": config,
        "vocab": meta["vocab"],
        "epoch": meta.get("epoch", -1),
        "provenance": provenance,
    }
    return state, shipped


def main(run_dirs: list[str], name: str = "best") -> None:
    if name not in SHIPPED_WEIGHTS.values():
        raise SystemExit(f"ship as one of {', '.join(SHIPPED_WEIGHTS.values())}, not {name!r}")
    members: dict[int, tuple[_Weights, dict[str, Any], Path]] = {}
    for run_dir in map(Path, run_dirs):
        state, shipped = _member(run_dir, name)
        seed = shipped["config"]["seed"]
        if seed in members:
            raise SystemExit(f"{run_dir} and {members[seed][2]} are both seed {seed}")
        members[seed] = (_Weights(state), shipped, run_dir)
    config = next(iter(members.values()))[1]["config"]
    dataset = TRAIN_DATASETS[TrainData(config["train"]["data"])][0]  # the one it selects on
    folder = WEIGHTS / name
    folder_of = {seed: folder / f"seed-{seed}" for seed in sorted(members)}
    for seed, member in folder_of.items():
        save_weights(member / BEST, members[seed][0], members[seed][1])
    loaded = load_runs(list(folder_of.values()))  # each once; one vocabulary, or refused
    alone = [evaluate_members([m], "dev", dataset=dataset).metrics for m in loaded]
    own = dict(zip(folder_of, alone, strict=True))
    dev = evaluate_members(loaded, "dev", dataset=dataset).metrics
    for seed, member in folder_of.items():
        weights, shipped, _ = members[seed]
        extra = {"dev_metrics": dev, "member_dev_metrics": own[seed]}
        save_weights(member / BEST, weights, shipped | extra)
    for stale in folder.glob("seed-*"):
        if stale not in folder_of.values():
            try:
                shutil.rmtree(stale)
            except OSError as err:
                raise SystemExit(
                    f"error: cannot remove the old member {stale}: {err.strerror}"
                ) from None
    size = sum((d / BEST).stat().st_size for d in folder_of.values()) / 1e6
    print(
        f"wrote {len(folder_of)} member(s) under {folder} ({size:.1f} MB); {dataset} dev {json.dumps(dev)}"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders, one per member")
    parser.add_argument("--name", default="best", choices=sorted(SHIPPED_WEIGHTS.values()))
    args = parser.parse_args()
    try:  # a refused write or a bad run folder: one line, no traceback
        main(args.runs, args.name)
    except BlockmoverError as err:
        raise SystemExit(f"error: {err}") from None
