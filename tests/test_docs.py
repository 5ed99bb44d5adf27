"""The manual's code runs: every ```python block of README.md and docs/*.md, one test per page.

A page's blocks run in order in one fresh namespace, so a block may use the names defined by the blocks
above it on the same page. Each page runs in a temporary working directory (files it writes go there) with
`F1RACE_CACHE_DIR` pointed at a temporary directory (datasets are generated afresh, the user's cache is
never touched) and matplotlib on its headless Agg backend.

Conventions for writers of docs pages:
- Blocks fenced ```python are run; keep them fast (small datasets such as
  `DatasetConfig(track="hairpin", laps=0.3)`, `epochs=2`, a few hundred steps): a page should run in seconds.
- A block fenced ```python no-run is compiled (it must parse) but not run. Use it only for code that needs
  files the repository does not ship (an F1TENTH racetracks checkout) or a display (pygame's human window).
- Other fences (```bash, ```text, plain ```) are never run.
Tracebacks name the page and its line numbers.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^(?P<indent>\s*)```(?P<info>[^`]*)$")


def python_blocks(text: str) -> list[tuple[int, str, bool]]:
    """(first code line number (1-based), code, runnable) for every ```python block of a markdown text."""
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        match = FENCE.match(lines[i])
        if match is None:
            i += 1
            continue
        indent, info = match["indent"], match["info"].split()
        start, i = i + 1, i + 1
        while i < len(lines) and lines[i].strip() != "```":
            i += 1
        if i == len(lines):
            raise ValueError(f"code fence opened on line {start} is never closed")
        if info and info[0] == "python":
            code = "\n".join(line[len(indent) :] if line.startswith(indent) else line for line in lines[start:i])
            blocks.append((start + 1, code, "no-run" not in info[1:]))
        i += 1
    return blocks


def test_block_parser():
    text = "x\n```python\na = 1\n```\n```bash\nls\n```\n  ```python no-run\n  b = 2\n  ```\n```\nplain\n```\n"
    assert python_blocks(text) == [(3, "a = 1", True), (9, "b = 2", False)]


def test_readme_has_runnable_examples():
    assert any(runnable for _, _, runnable in python_blocks((ROOT / "README.md").read_text()))


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_page_code_runs(page: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    work, cache = tmp_path / "work", tmp_path / "cache"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("F1RACE_CACHE_DIR", str(cache))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace = {"__name__": "__docs__"}
    for line, code, runnable in python_blocks(page.read_text()):
        # pad with blank lines so that a traceback shows the page's own line numbers
        compiled = compile("\n" * (line - 1) + code, str(page), "exec")  # no-run blocks must parse too
        if runnable:
            exec(compiled, namespace)
