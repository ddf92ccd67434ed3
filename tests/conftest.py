import os
import warnings

import jax

jax.config.update("jax_enable_x64", True)
warnings.filterwarnings("ignore", category=FutureWarning, module="arviz")

# No test writes into the user's compilation cache: the CLI's cache stays off in-process;
# tests/test_cache.py switches it on only in subprocesses with a temporary XDG_CACHE_HOME.
os.environ["CEMBOND_NO_CACHE"] = "1"

import pytest  # noqa: E402

# The report, browser and docs-example tests read one tiny CLI calibration of the bundled
# reference campaign (SYNTHETIC data). No clock spread (clock_nodes = 1): the folder's
# contents are what these tests read, and the spread's nodes multiply the forward cost by five.
_TINY_TOML = ("[sampler]\ninit_candidates = 32\ninit_steps = 100\n"
              "[model]\nclock_nodes = 1\nn_nodes = 16\n")
_TINY_ARGV = ["calibrate", "--chains", "2", "--warmup", "50", "--draws", "50"]
_RUN_ENV = "CEMBOND_TEST_CALIBRATION_RUN"  # its folder, when a background process makes it
_NEEDS_RUN = ("test_report.py", "test_doctests.py")
_RUN_WAIT_S = 1800
_background = {}


def _wants_run(config) -> bool:
    """Whether the session may collect a test that reads the tiny calibration: a folder
    (the whole suite) or one of the files that do."""
    from pathlib import Path

    for arg in config.args:
        path = Path(str(arg).split("::")[0])
        if path.is_dir() or path.name in _NEEDS_RUN:
            return True
    return False


def pytest_sessionstart(session):
    """Start the tiny calibration in a background process as the session starts (on the
    controller, before pytest-xdist starts its workers, which inherit where it goes), so
    that it runs beside the first test files instead of one worker calibrating while the
    other waits idle for it (~2 min of a cold 2-core suite). It is the CLI's own process
    (its chains by pmap, as a user's run); in-process ``main`` would run them in turn."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    config = session.config
    if hasattr(config, "workerinput") or os.environ.get(_RUN_ENV) or not _wants_run(config):
        return
    base = Path(tempfile.mkdtemp(prefix="cembond-test-run-"))
    (base / "tiny.toml").write_text(_TINY_TOML)
    script = ("import sys, traceback\nfrom cembond_jax.cli import main\n"
              "try:\n    rc = str(main(sys.argv[2:]))\n"
              "except BaseException as exc:\n    traceback.print_exc()\n    rc = repr(exc)\n"
              "open(sys.argv[1], 'w').write(rc)\n")
    argv = [*_TINY_ARGV, "--config", str(base / "tiny.toml"), "--out", str(base / "reference")]
    with open(base / "log.txt", "w") as log:
        _background["proc"] = subprocess.Popen(
            [sys.executable, "-c", script, str(base / "rc"), *argv], stdout=log,
            stderr=subprocess.STDOUT, env={**os.environ, "MPLBACKEND": "Agg"})
    _background["base"] = base
    os.environ[_RUN_ENV] = str(base)


def pytest_sessionfinish(session):
    import shutil

    proc = _background.pop("proc", None)
    if proc is not None:
        if proc.poll() is None:  # the session ended (or was stopped) before it did
            proc.terminate()
            proc.wait(timeout=30)
        shutil.rmtree(_background.pop("base"), ignore_errors=True)
        os.environ.pop(_RUN_ENV, None)


def _background_run(base):
    """The background calibration's folder, once its process has finished."""
    import time
    from pathlib import Path

    base, t0 = Path(base), time.monotonic()
    while not (base / "rc").is_file():
        if time.monotonic() - t0 > _RUN_WAIT_S:
            pytest.fail(f"the background calibration in {base} did not finish in "
                        f"{_RUN_WAIT_S} s")
        time.sleep(0.5)
    rc = (base / "rc").read_text()
    if rc != "0":
        log = (base / "log.txt").read_text()[-3000:]
        pytest.fail(f"the background calibration failed ({rc}):\n{log}")
    return base / "reference"


def _tiny_calibration(base):
    from cembond_jax.cli import main

    cfg = base / "tiny.toml"
    cfg.write_text(_TINY_TOML)
    out = base / "reference"
    assert main([*_TINY_ARGV, "--config", str(cfg), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def calibration_run(tmp_path_factory):
    """Output folder of one tiny CLI calibration of the bundled reference campaign (SYNTHETIC
    data), made once per session for the report, browser and docs-example tests, which
    only read it (or copy it first).

    The whole suite starts it in a background process (:func:`pytest_sessionstart`) and
    waits here for it. Otherwise (one file run alone, say) it calibrates in-process; under
    pytest-xdist the workers then share it (pytest-xdist's recipe for a session fixture
    computed once): the first to need it calibrates in this session's base folder under a
    file lock, the others wait and read the same folder."""
    if os.environ.get(_RUN_ENV):
        return _background_run(os.environ[_RUN_ENV])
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
