"""Every ```python block of docs/python/*.md runs (blocks of one page share a namespace, in a scratch dir)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs" / "python"
PAGES = sorted(DOCS.glob("*.md"))


def test_the_pages_exist():
    assert {p.stem for p in PAGES} >= {"inputs", "results", "threads", "persistence", "wheel"}


@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_examples_run(page, tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    if page.stem in ("inputs", "results", "threads", "persistence"):
        assert blocks, f"{page.name} has no runnable example"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    for k, code in enumerate(blocks):
        exec(compile(code, f"{page.name} block {k + 1}", "exec"), namespace)
