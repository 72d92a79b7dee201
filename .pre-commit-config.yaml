# The checks .ci/run makes, as local hooks on the project's venv (.venv/bin/..., see README
# "Two commands"): `pre-commit install --hook-type pre-commit --hook-type pre-push`.
# ruff and mypy on every commit; the quick tests (`-m "not slow"`) before a push; CI also runs
# the slow ones.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
      - id: pytest-quick
        name: pytest -m "not slow"
        entry: .venv/bin/pytest -q -m "not slow"
        language: system
        types: [python]
        pass_filenames: false
        stages: [pre-push]
