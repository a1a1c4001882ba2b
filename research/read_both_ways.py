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

import yaml
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from blockmover.config import config_from_dict


def read_both_ways(source: Path, copy: Path, choice: str) -> None:
    shutil.copytree(source, copy)
    for cache in copy.glob("eval-*.json"):
        cache.unlink()
    for weights in copy.glob("*.safetensors"):
        tensors = load_file(str(weights))
        with safe_open(str(weights), framework="pt") as handle:
            meta = dict(handle.metadata() or {})
        config = json.loads(meta["config"])
        config["model"]["mirror_average"] = choice
        config_from_dict(config)  # the key is known and typed
        meta["config"] = json.dumps(config)
        save_file(tensors, str(weights), metadata=meta)
    if (copy / "config.json").exists():
        config = json.loads((copy / "config.json").read_text())
        config["model"]["mirror_average"] = choice
        (copy / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        (copy / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))


if __name__ == "__main__":
    choice, pairs = sys.argv[1] if len(sys.argv) > 1 else "", sys.argv[2:]
    if not pairs or len(pairs) % 2:
        sys.exit(__doc__)
    for src, dst in zip(pairs[::2], pairs[1::2], strict=True):
        read_both_ways(Path(src), Path(dst), choice)
        print(f"{dst}: {src} read both ways ({choice})")
