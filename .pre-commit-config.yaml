# pre-commit install   (then every commit runs what scripts/test.sh checks before pytest)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7  # the ruff the test extras install
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: local
    hooks:
      - id: mypy
        name: mypy (src/, in the project's .venv)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
