#!/usr/bin/env bash
# The main job on a fresh machine: install, train the paper's full model (seed 0), and print its
# test metrics next to the paper's. About two minutes on a 2-core CPU after the install.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/blockmover train --config full --seed 0 --out runs/full-0
.venv/bin/blockmover evaluate runs/full-0 --split test
