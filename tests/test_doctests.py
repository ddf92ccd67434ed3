"""The examples in the public docstrings run and print what they say, and the Python
examples in README.md and docs/*.md run."""

import doctest
import importlib

import pytest
from _markdown import python_blocks, run_block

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
# The blocks that read a run folder run in tests/test_report.py, beside the other readers of
# the session's tiny calibration, so that one worker makes it while the other goes on.


@pytest.mark.parametrize("code", list(python_blocks(needs_run=False)))
def test_markdown_examples_run(code, request, tmp_path, monkeypatch):
    """Every ```python block of README.md and docs/*.md that needs no run folder runs."""
    run_block(code, request, tmp_path, monkeypatch)
