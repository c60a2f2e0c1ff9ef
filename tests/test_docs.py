"""The errata must cite tests that exist, and cover every equation of the source document."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_errata_cites_existing_tests():
    text = (ROOT / "docs" / "model.md").read_text("utf-8")
    cited = set(re.findall(r"(test_\w+\.py)::(test_\w+)", text))
    assert len(cited) >= 10
    for file, name in cited:
        source = (ROOT / "tests" / file).read_text("utf-8")
        assert re.search(rf"^def {name}\(", source, re.M), f"docs/model.md cites {file}::{name}, which does not exist"


def test_errata_examines_every_equation():
    text = (ROOT / "docs" / "model.md").read_text("utf-8")
    headings = " ".join(re.findall(r"^### Eqs?\. ([^:]+):", text, re.M))
    numbers = set()
    for a, b in re.findall(r"(\d+)(?:\s*(?:–|-|and)\s*(\d+))?", headings):
        numbers.update(range(int(a), int(b or a) + 1))
    assert set(range(1, 19)) <= numbers, sorted(set(range(1, 19)) - numbers)


def test_readme_python_example_runs(capsys):
    text = (ROOT / "README.md").read_text("utf-8")
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    exec(compile(block, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "completed" in out
