# pre-commit install  (then ruff and pyright run on every commit, as in .ci/run)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.8.4
    hooks:
      - id: ruff
      - id: ruff-format
  # pyright of the environment the project is installed in (`pip install -e ".[test]"`): it
  # needs jax, diffrax and equinox to check the public modules ([tool.pyright] in pyproject.toml)
  - repo: local
    hooks:
      - id: pyright
        name: pyright (public modules)
        entry: pyright
        language: system
        types: [python]
        pass_filenames: false
