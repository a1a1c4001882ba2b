#!/usr/bin/env bash
# Rewrite constraints.txt, the exact versions CI passes with, from the venv that just passed:
#   bash scripts/test.sh && bash scripts/refresh-constraints.sh
# To move to newer versions: delete .venv, install without the pins
#   (python3 -m venv .venv && .venv/bin/pip install "torch==2.13.0" -e ".[test]"), run the tests,
# then this script, and commit constraints.txt with the test run. The ranges in pyproject.toml
# stay for people who install blockmover into their own environment.
set -euo pipefail
cd "$(dirname "$0")/.."
{
  echo "# The versions CI passed with (pip freeze of .venv, without blockmover itself)."
  echo "# Used by scripts/setup.sh as pip -c; refresh with scripts/refresh-constraints.sh."
  echo "# torch's local label (+cpu) is dropped: torch==2.13.0 matches the CPU build here and"
  echo "# the same release elsewhere."
  .venv/bin/pip freeze --exclude-editable --exclude blockmover \
    | sed -E 's/^(torch==[^+]+)\+.*/\1/'
} > constraints.txt
echo "wrote constraints.txt ($(grep -vc '^#' constraints.txt) pins)"
