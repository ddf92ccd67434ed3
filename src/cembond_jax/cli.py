"""The ``cembond`` command line: thin wrappers that parse, read, compute and write.

JAX and the numerical modules are imported inside each command, so ``cembond --help``
answers without starting JAX. Every user mistake ends as ``error: <one line>`` on stderr with
exit code 2 and no traceback (see :func:`main`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from typing import Annotated

import typer

app = typer.Typer(
    name="cembond",
    help=(
        "Liquid-to-solid bonding in drying brine-wetted granular media: kinetics of the "
        "crystallization index, compressive strength, Bayesian calibration and design of "
        "drying conditions. Units: hours, millimetres, mm^2/h, kPa."
    ),
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(
    limit: Annotated[
        list[str] | None,
        typer.Option(
            "--limit", metavar="NAME=VALUE",
            help="Lift a resource limit for this run, e.g. n_nodes=4096 (limits: n_nodes, "
            "times, t_h, draws, iters, rows, samples, chains; docs/data.md §8).",
        ),
    ] = None,
    no_cache: Annotated[
        bool,
        typer.Option("--no-cache", help="Do not use the persistent compilation cache "
                     "(also: CEMBOND_NO_CACHE=1)."),
    ] = False,
) -> None:
    """Liquid-to-solid bonding in drying granular media (units: h, mm, mm^2/h, kPa)."""
    from ._cache import configure_for_cli
    from ._limits import lift, reset

    reset()
    lift(limit)
    configure_for_cli(no_cache)


def _register() -> None:
    # Each command module imports only typer at top level; the numerics load in the bodies.
    from ._cli_batch import register as reg_batch
    from ._cli_cache import register as reg_cache
    from ._cli_simulate import register as reg_simulate
    from .calibration._cli import register as reg_calibration
    from .data._cli import register as reg_data
    from .design._cli import register as reg_design
    from .report._cli import register as reg_report

    for reg in (reg_simulate, reg_data, reg_calibration, reg_design, reg_report, reg_cache,
                reg_batch):
        reg(app)


_register()


def _usage_error_class():
    # typer >= 0.2x vendors click; find its UsageError through a public subclass.
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


def _run_command(argv) -> int:
    """The command itself (in the worker thread): parse, run, map errors to exit codes."""
    from ._errors import UserError, one_line, print_warnings

    usage_error = _usage_error_class()
    try:
        with print_warnings():
            rv = app(args=argv, prog_name="cembond", standalone_mode=False)
    except usage_error as exc:
        msg = exc.format_message().replace("\n", " ")
        print(f"error: {msg}", file=sys.stderr)
        return 2
    except UserError as exc:
        print(f"error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"error: {exc.filename}: no such file", file=sys.stderr)
        return 2
    except typer.Exit as exc:
        return int(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        print("error: aborted", file=sys.stderr)
        return 1
    except Exception as exc:
        if any(c.__name__ == "Abort" for c in type(exc).__mro__):
            print("error: aborted", file=sys.stderr)
            return 1
        raise
    return int(rv or 0)


_SIGNAL_EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}


def _interrupted(signum, frame) -> None:  # noqa: ARG001
    """Ctrl-C / SIGTERM: remove every uncommitted output, say so, exit at once.

    ``os._exit`` skips the interpreter's teardown, which with XLA threads still computing
    (parallel chains on several CPU devices) is what used to crash with a segfault.
    """
    from ._io import cleanup_uncommitted

    cleanup_uncommitted(hold=True)  # waits for a rename in progress; no new one starts
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    os.write(2, b"error: interrupted\n")
    os._exit(_SIGNAL_EXIT.get(signum, 130))


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``) and return the exit status.

    The command runs in a worker thread while the main thread waits for it and handles
    SIGINT and SIGTERM (:func:`_interrupted`): the numerics can sit in one long XLA call,
    during which a Python signal handler in that thread would not run.
    """
    from ._outputs import release_all

    in_main = threading.current_thread() is threading.main_thread()
    if not in_main:  # e.g. called from a thread of a test: no signal handling
        try:
            return _run_command(argv)
        finally:
            release_all()
    old = {s: signal.signal(s, _interrupted) for s in _SIGNAL_EXIT}
    result: dict = {}

    def target():
        try:
            result["rc"] = _run_command(argv)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread
            result["exc"] = exc

    worker = threading.Thread(target=target, name="cembond-command", daemon=True)
    try:
        worker.start()
        while worker.is_alive():
            worker.join(0.2)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        release_all()
    if "exc" in result:
        raise result["exc"]
    return result["rc"]


MALLOC_ARENAS = 2
"""glibc malloc arenas of a ``cembond`` process (docs/performance.md §5): with glibc's
default (8 per core) the XLA threads of the four chains each grow an arena of their own."""
_M_ARENA_MAX = -8  # glibc's mallopt parameter number (malloc.h)


def limit_malloc_arenas(n: int = MALLOC_ARENAS) -> bool:
    """Cap glibc's malloc arenas at ``n`` for this process (``mallopt(M_ARENA_MAX, n)``),
    before any thread starts; a ``MALLOC_ARENA_MAX`` or ``GLIBC_TUNABLES`` arena setting in
    the environment wins (glibc read it at start-up). True when the cap was set; False
    elsewhere (not glibc, or refused)."""
    if (os.environ.get("MALLOC_ARENA_MAX") or "malloc.arena_max" in
            os.environ.get("GLIBC_TUNABLES", "") or not sys.platform.startswith("linux")):
        return False
    import ctypes

    try:
        return bool(ctypes.CDLL("libc.so.6").mallopt(_M_ARENA_MAX, int(n)))
    except (OSError, AttributeError):  # musl or another libc: keep its allocator as it is
        return False


def run() -> None:
    """Console-script entry: ``sys.exit(main())``, with the malloc arenas capped first
    (:func:`limit_malloc_arenas`)."""
    limit_malloc_arenas()
    sys.exit(main())


if __name__ == "__main__":
    run()
