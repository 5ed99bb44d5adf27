# The same lint as CI (.ci/run): `pre-commit install` once, then ruff runs on every commit.
# rev pins the ruff release used to format and check the tree (the [dev] extra pins the same ruff==0.17.7);
# raise it together with the ruff in your environment so that pre-commit and CI agree.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check    # ruff check (the rules in pyproject.toml [tool.ruff.lint])
      - id: ruff-format   # ruff format (rewrites files; CI runs `ruff format --check`)
