# pre-commit install: ruff's lint (with its safe fixes) and format on every commit, as CI checks them
# (`ruff check .` and `ruff format --check .`, configured in pyproject.toml's [tool.ruff]).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
