"""The ```python blocks of README.md and docs/*.md, as test parameters (tests/test_doctests.py
runs those that need no run folder, tests/test_report.py those that read one)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# A block right after "<!-- example not run: REASON -->" is skipped, with its reason shown.
_BLOCK = re.compile(r"(?:<!-- example not run: (.*?) -->\n)?^```python\n(.*?)^```", re.S | re.M)


def _needs_run(code: str) -> bool:
    """Whether a block reads a run folder (``run/`` or ``runs/reference``)."""
    return "run/" in code or "runs/" in code


def python_blocks(*, needs_run: bool):
    """pytest params of the blocks that do (or do not) read a run folder, id FILE:LINE."""
    for path in DOC_FILES:
        text = path.read_text()
        for m in _BLOCK.finditer(text):
            if _needs_run(m.group(2)) != needs_run:
                continue
            line = text.count("\n", 0, m.start(2))
            marks = [pytest.mark.skip(reason=m.group(1))] if m.group(1) else []
            yield pytest.param(m.group(2), id=f"{path.relative_to(ROOT)}:{line}", marks=marks)


def run_block(code, request, tmp_path, monkeypatch):
    """Run one block in ``tmp_path``; a block that reads a run folder (``run/`` or
    ``runs/reference``) gets the session's tiny calibration there."""
    if _needs_run(code):
        run = request.getfixturevalue("calibration_run")
        (tmp_path / "runs").mkdir()
        (tmp_path / "runs" / "reference").symlink_to(run)
        (tmp_path / "run").symlink_to(run)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, request.node.callspec.id, "exec"), {"__name__": "__doc_example__"})
