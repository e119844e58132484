# `pip install pre-commit && pre-commit install`: ruff's lint and format on every commit, as .ci/run checks them
# (the ruff installed by `pip install -c requirements.lock -e ".[dev]"`; pyproject.toml holds its settings).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
