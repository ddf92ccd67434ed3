"""``cembond report RUN_DIR``: rebuild the report of a calibration folder."""

from __future__ import annotations

import sys

import typer


def report_cmd(
    run_dir: str = typer.Argument(..., metavar="RUN_DIR",
                                  help="Calibration output folder (cembond calibrate "
                                  "--out)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a report.html that "
                                   "cembond did not write (or that was changed)."),
) -> None:
    """Rebuild RUN_DIR/report.html from the folder's files (also older folders)."""
    from ._render import write_report

    path = write_report(run_dir, overwrite=overwrite)
    print(f"wrote {path}", file=sys.stderr)


def register(app: typer.Typer) -> None:
    app.command("report")(report_cmd)
