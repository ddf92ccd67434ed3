"""The examples in the public docstrings run and print what they say, and the Python
examples in README.md and docs/*.md run."""

import doctest
import importlib
import re
from pathlib import Path

import pytest

MODULES = [
    "cembond_jax._params",
    "cembond_jax._simulate",
    "cembond_jax.kinetics._clogging",
    "cembond_jax.kinetics._exact",
    "cembond_jax.kinetics._flux",
    "cembond_jax.physics._drying",
    "cembond_jax.physics._upscaling",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


# --------------------------------------------------------------------------- Markdown examples

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# A block right after "<!-- example not run: REASON -->" is skipped, with its reason shown.
_BLOCK = re.compile(r"(?:<!-- example not run: (.*?) -->\n)?^```python\n(.*?)^```", re.S | re.M)


def _python_blocks():
    for path in DOC_FILES:
        text = path.read_text()
        for m in _BLOCK.finditer(text):
            line = text.count("\n", 0, m.start(2))
            marks = [pytest.mark.skip(reason=m.group(1))] if m.group(1) else []
            yield pytest.param(m.group(2), id=f"{path.relative_to(ROOT)}:{line}", marks=marks)


@pytest.mark.parametrize("code", list(_python_blocks()))
def test_markdown_examples_run(code, request, tmp_path, monkeypatch):
    """Every ```python block of README.md and docs/*.md runs; blocks that read a run folder
    (``run/`` or ``runs/reference``) get the session's tiny calibration there."""
    if "run/" in code or "runs/" in code:
        run = request.getfixturevalue("calibration_run")
        (tmp_path / "runs").mkdir()
        (tmp_path / "runs" / "reference").symlink_to(run)
        (tmp_path / "run").symlink_to(run)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, request.node.callspec.id, "exec"), {"__name__": "__doc_example__"})
