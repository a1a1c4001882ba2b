"""Copy trained run folders so that they read worlds both ways (`model.mirror_average`).

The weights are the same tensors; only the config they carry (in the weights' metadata, and in
config.json and config.yaml where the folder has them) gains `model.mirror_average: CHOICE`, and
the copies' cached evaluations (`eval-*.json`) are dropped, so `compare` scores them afresh. For
the v9 arms of `research/best-v9-rule.md`:

    python research/read_both_ways.py every K/e30-fold0-0 K/m30-fold0-0 [SRC DST ...]
"""

import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

from blockmover.checkpoint import load_weights, save_weights, write_text
from blockmover.config import config_from_dict, config_to_dict, config_yaml


def read_both_ways(source: Path, copy: Path, choice: str) -> None:
    shutil.copytree(source, copy)
    for cache in copy.glob("eval-*.json"):
        cache.unlink()
    cfg = None
    for weights in copy.glob("*.safetensors"):
        state, meta = load_weights(weights)
        values = {**meta["config"], "model": {**meta["config"]["model"], "mirror_average": choice}}
        cfg = config_from_dict(values)  # the key is known and typed
        meta["config"] = config_to_dict(cfg)
        save_weights(weights, SimpleNamespace(state_dict=lambda state=state: state), meta)
    if cfg is not None and (copy / "config.json").exists():  # as the trainer writes them
        write_text(copy / "config.yaml", config_yaml(cfg))
        write_text(copy / "config.json", json.dumps(config_to_dict(cfg), indent=2))


if __name__ == "__main__":
    choice, pairs = sys.argv[1] if len(sys.argv) > 1 else "", sys.argv[2:]
    if not pairs or len(pairs) % 2:
        sys.exit(__doc__)
    for src, dst in zip(pairs[::2], pairs[1::2], strict=True):
        read_both_ways(Path(src), Path(dst), choice)
        print(f"{dst}: {src} read both ways ({choice})")
