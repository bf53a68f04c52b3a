# `pip install pre-commit && pre-commit install`: ruff lints and formats the staged files at
# each commit, with the configuration in pyproject.toml and the version the test extra pins
# (installed from the package index, so no hook repository has to be fetched).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.5"]
        types_or: [python, pyi, jupyter]
        require_serial: true
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.5"]
        types_or: [python, pyi, jupyter]
        require_serial: true
