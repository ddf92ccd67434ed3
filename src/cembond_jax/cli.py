"""The ``cembond`` command line: thin wrappers that parse, read, compute and write.

JAX and the numerical modules are imported inside each command, so ``cembond --help``
answers without starting JAX. Every user mistake ends as ``error: <one line>`` on stderr with
exit code 2 and no traceback (see :func:`main`).
"""

from __future__ import annotations

import sys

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
    no_cache: bool = typer.Option(False, "--no-cache", help="Do not use the persistent "
                                  "compilation cache (also: CEMBOND_NO_CACHE=1)."),
) -> None:
    """Liquid-to-solid bonding in drying granular media (units: h, mm, mm^2/h, kPa)."""
    from ._cache import configure_for_cli

    configure_for_cli(no_cache)


def _register() -> None:
    # Each command module imports only typer at top level; the numerics load in the bodies.
    from ._cli_batch import register as reg_batch
    from ._cli_cache import register as reg_cache
    from ._cli_simulate import register as reg_simulate
    from .calibration._cli import register as reg_calibration
    from .data._cli import register as reg_data
    from .design._cli import register as reg_design

    for reg in (reg_simulate, reg_data, reg_calibration, reg_design, reg_cache,
                reg_batch):
        reg(app)


_register()


def _usage_error_class():
    # typer >= 0.2x vendors click; find its UsageError through a public subclass.
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``) and return the exit status."""
    from ._errors import UserError

    usage_error = _usage_error_class()
    try:
        rv = app(args=argv, prog_name="cembond", standalone_mode=False)
    except usage_error as exc:
        msg = exc.format_message().replace("\n", " ")
        print(f"error: {msg}", file=sys.stderr)
        return 2
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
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


def run() -> None:
    """Console-script entry: ``sys.exit(main())``."""
    sys.exit(main())


if __name__ == "__main__":
    run()
