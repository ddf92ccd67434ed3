"""The calibration report: one self-contained HTML page per run folder.

``write_report(run_dir)`` reads a calibration output folder through its files
(posterior.nc, summary.csv, run.json, diagnostics.txt, the figures) and writes
``report.html`` beside them: data summary, priors against posteriors, the parameter table,
sampler diagnostics with verdicts, fit figures, misfit checks, prediction bands and
provenance. Figures are embedded, so the file opens from disk with no network access.
``render_design`` makes the same kind of page (``design.html``) of a ``cembond design``
output.
"""

from __future__ import annotations

from .._lazy import lazy_exports

_API = {
    "write_report": "._render",
    "render_report": "._render",
    "report_context": "._render",
    "provenance": "._render",
    "write_report_or_warn": "._render",
    "render_design": "._design",
    "map_equations": "._design",
    "read_design": "._design",
    "read_run": "._run",
    "RunFolder": "._run",
    "data_checksum": "._run",
    "misfit_rows": "._checks",
    "sampler_verdicts": "._checks",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _API, globals())
