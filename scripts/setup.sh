#!/usr/bin/env bash
# Create .venv and install blockmover with its test tools, Ray (the `ray` extra) and the documentation
# site's tools (the `docs` extra), at the exact
# versions CI passed with (constraints.txt; refresh it with scripts/refresh-constraints.sh).
# torch==2.13.0 first: on these machines it is the CPU build (a plain version range would pull a
# multi-GB CUDA build).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/pip install -q -c constraints.txt "torch==2.13.0"
.venv/bin/pip install -q -c constraints.txt -e ".[test,ray,docs]"
