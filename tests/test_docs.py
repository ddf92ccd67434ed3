"""The documentation site builds with ``mkdocs build --strict`` and its API reference lists
every public name of ``cembond_jax`` and of its public subpackages."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _hooks():
    spec = importlib.util.spec_from_file_location("mkdocs_hooks", ROOT / "mkdocs_hooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q",
                          "-f", str(ROOT / "mkdocs.yml"), "-d", str(out)],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    return out


def test_site_has_every_page(site):
    for page in ("index.html", "getting-started/index.html", "model/index.html",
                 "data/index.html", "calibration/index.html", "design/index.html",
                 "api/index.html"):
        assert (site / page).is_file(), page
    assert (site / "img" / "report.png").is_file()
    assert "fonts.googleapis" not in (site / "index.html").read_text()  # nothing fetched


def test_api_reference_lists_every_public_name(site):
    import cembond_jax

    hooks = _hooks()
    html = (site / "api" / "index.html").read_text()
    assert set(hooks.public_names("cembond_jax")) == set(cembond_jax.__all__)
    for pkg in hooks.PACKAGES:
        names = hooks.public_names(pkg)
        assert names, pkg
        for name in names:
            # documented under this package, or linked to where it is documented
            assert f"{pkg}.{name}" in html, f"{pkg}.{name} missing from the API reference"
    # the docstrings themselves are rendered (first lines of two of them)
    assert "A bad input: the message names what is wrong" in html  # UserError
    assert "Read a calibration output folder" in html  # report.read_run
