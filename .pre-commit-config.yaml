# pre-commit hooks: `pre-commit install` once, then they run on every commit (`pre-commit run --all-files` by hand).
# The same checks run in `scripts/bootstrap.sh test` (and so in .ci/run) before the tests; the configuration of
# both tools is in pyproject.toml.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8  # keep in step with the ruff of the dev extra
    hooks:
      - id: ruff
        args: [--no-fix]
  - repo: local
    hooks:
      # mypy from the project's environment (it needs numpy's and the project's own types): the files are
      # the ones [tool.mypy] names, so the hook checks the packages as a whole, not the changed files
      - id: mypy
        name: mypy (flexopt/model, flexopt/control, flexopt/simulation)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
