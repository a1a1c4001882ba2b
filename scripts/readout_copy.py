"""Copy runs' `best` weights with another `loss.readout` in their config: the same weights, read
out another way, to score without training (issue 13; docs/fidelity.md).

    python scripts/readout_copy.py KFOLD/sm KFOLD/smpost expectation --folds 4 [--seeds 0]
    python scripts/compare_runs.py KFOLD/sm KFOLD/smpost --folds 4 --seeds 0

Without `--folds` the runs are `PREFIX-S` for the seeds given.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

from compare_runs import seeds_of

from blockmover.checkpoint import BEST, load_weights, save_weights
from blockmover.config import TargetReadout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="the runs' prefix, e.g. KFOLD/sm")
    parser.add_argument("target", help="the copies' prefix, e.g. KFOLD/smpost")
    parser.add_argument("readout", choices=[str(r) for r in TargetReadout])
    parser.add_argument("--folds", type=int, default=0, help="k-fold runs PREFIX-foldF-S")
    parser.add_argument("--seeds", default="0", help="a seed or a range, e.g. 0-7 (default 0)")
    args = parser.parse_args()
    folds = [f"fold{f}-" for f in range(args.folds)] if args.folds else [""]
    for seed in seeds_of(args.seeds):
        for fold in folds:
            source, target = (
                Path(f"{args.source}-{fold}{seed}"),
                Path(f"{args.target}-{fold}{seed}"),
            )
            tensors, meta = load_weights(source / BEST)
            meta["config"]["loss"]["readout"] = args.readout
            target.mkdir(parents=True, exist_ok=True)
            save_weights(target / BEST, SimpleNamespace(state_dict=tensors.copy), meta)
            print(target)


if __name__ == "__main__":
    main()
