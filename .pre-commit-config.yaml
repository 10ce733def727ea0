# pre-commit install   (once per clone; then every `git commit` runs these on the staged files)
# pre-commit run --all-files   (everything; ruff-format would reformat the whole tree: not yet)
# The ruff hooks run the same ruff as `make lint`, pinned here and installed by pre-commit itself.
exclude: ^(results/|tests/data/|docs/results\.md$|docs/provenance\.md$)   # generated records and documents
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.8"]
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.8"]
        types_or: [python, pyi]
  - repo: https://github.com/pre-commit/pre-commit-hooks
    rev: v5.0.0
    hooks:
      - id: check-yaml
      - id: end-of-file-fixer
      - id: check-added-large-files
        args: ["--maxkb=1024"]
      - id: check-merge-conflict
