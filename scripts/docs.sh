#!/usr/bin/env bash
# Build the documentation site strictly (as CI does) and serve it on http://127.0.0.1:8001/,
# rebuilding on every change to docs/, mkdocs.yml or a docstring in src/.
#   bash scripts/docs.sh            # build and serve
#   bash scripts/docs.sh build      # build into site/ only
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/mkdocs ] || bash scripts/setup.sh
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict
if [ "${1:-serve}" != build ]; then
  NO_MKDOCS_2_WARNING=1 exec .venv/bin/mkdocs serve --strict --dev-addr 127.0.0.1:8001 --watch src
fi
