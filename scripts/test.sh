#!/usr/bin/env bash
# The test suite on a fresh machine: install, lint, check formatting and types, build the documentation
# site (strict: a broken link or a missing API name fails it), then pytest. Where apt is usable (root on
# Debian), Debian's chromium is installed so the browser test of the page runs instead of skipping.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if ! command -v chromium >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
    || echo "chromium could not be installed; the browser test will skip"
fi
.venv/bin/ruff check src tests benchmarks scripts
.venv/bin/ruff format --check src tests benchmarks scripts
.venv/bin/mypy
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --site-dir "${BLOCKMOVER_SITE:-site}"
.venv/bin/python -m pytest -q "$@"
