# Lint on every commit: pip install pre-commit && pre-commit install (or pre-commit run --all-files).
# The rules (E, F, I, UP; line length 120) live in pyproject.toml; rev pins the ruff the `test` extra installs,
# and .ci/run runs the same check.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
