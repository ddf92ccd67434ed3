import os
import warnings

import jax

jax.config.update("jax_enable_x64", True)
warnings.filterwarnings("ignore", category=FutureWarning, module="arviz")

# No test writes into the user's compilation cache: the CLI's cache stays off in-process;
# tests/test_cache.py switches it on only in subprocesses with a temporary XDG_CACHE_HOME.
os.environ["CEMBOND_NO_CACHE"] = "1"

import pytest  # noqa: E402


def _tiny_calibration(base):
    from cembond_jax.cli import main

    cfg = base / "tiny.toml"
    # no clock spread (clock_nodes = 1): the folder's contents are what these tests read,
    # and the spread's nodes multiply the forward cost by five
    cfg.write_text("[sampler]\ninit_candidates = 32\ninit_steps = 100\n"
                   "[model]\nclock_nodes = 1\nn_nodes = 16\n")
    out = base / "reference"
    argv = ["calibrate", "--chains", "2", "--warmup", "50", "--draws", "50",
            "--config", str(cfg), "--out", str(out)]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="session")
def calibration_run(tmp_path_factory):
    """Output folder of one tiny CLI calibration of the bundled reference campaign (SYNTHETIC
    data), made once per session for the report, browser and docs-example tests.

    Under pytest-xdist the workers share it (pytest-xdist's recipe for a session fixture
    computed once): the first to need it calibrates in this session's base folder under a
    file lock, the others wait and read the same folder. (Each worker used to calibrate
    its own copy, both compiling at once: ~4 min of a cold CI suite.) The tests only
    read it, or copy it first."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return _tiny_calibration(tmp_path_factory.mktemp("calibration_run"))
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp().parent  # this session's, shared by its workers
    base = root / "calibration_run"
    with FileLock(str(root / "calibration_run.lock")):
        if (base / "reference" / "run.json").is_file():
            return base / "reference"
        base.mkdir(exist_ok=True)
        return _tiny_calibration(base)
