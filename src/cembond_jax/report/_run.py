"""A calibration output folder, read through its files (so older folders work too).

A folder is a run when it holds ``posterior.nc`` and ``summary.csv`` (what every version of
``cembond calibrate`` wrote); ``run.json``, ``diagnostics.txt`` and the figures are used when
present, and what an older folder lacks is reported as "not recorded".
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from .._errors import UserError

REQUIRED = ("posterior.nc", "summary.csv")
FIGURES = {  # file -> caption, in report order
    "fit_Ic.png": "I_c(t) of every series: posterior median, 50/90 % bands, data",
    "fit_sigma.png": "strength against I_c of every series: posterior median, 50/90 % bands, "
                     "samples",
    "trace.png": "traces of the scalar parameters (one colour per chain)",
    "pair.png": "pair plot (red: divergent transitions)",
    "fit_residuals.png": "posterior predictive PIT of every observation by time and series "
                         "(uniform under the model)",
    "prior_predictive.png": "what the priors imply before the data: I_c(t) and strength, "
                            "50/90 % bands and single draws, data on top",
}


@dataclasses.dataclass
class RunFolder:
    """What a calibration folder holds: its InferenceData, tables and text files."""

    path: Path
    idata: object  # arviz.InferenceData
    summary: object  # pandas DataFrame, index = parameter
    run: dict  # run.json ({} when absent)
    diagnostics_text: str | None
    figures: dict  # file name -> Path of the PNGs present

    @property
    def attrs(self) -> dict:
        """run.json, falling back to the posterior's attributes (JSON strings decoded)."""
        out = {}
        for k, v in dict(self.idata.posterior.attrs).items():
            if isinstance(v, str) and v[:1] in "[{":
                try:
                    v = json.loads(v)
                except ValueError:
                    pass
            out[k] = v
        out.update(self.run)
        return out

    @property
    def synthetic(self) -> bool:
        return bool(self.attrs.get("synthetic", False))


def read_run(path) -> RunFolder:
    """Read a calibration output folder; :class:`UserError` when it is not one."""
    import pandas as pd

    from ..calibration.internal import from_netcdf

    p = Path(path)
    if not p.is_dir():
        raise UserError(f"{p}: no such folder (give a calibration output folder)")
    missing = [f for f in REQUIRED if not (p / f).is_file()]
    if missing:
        raise UserError(f"{p}: not a calibration output folder (no {', '.join(missing)})")
    try:
        idata = from_netcdf(p / "posterior.nc")
    except Exception as exc:  # noqa: BLE001 - any unreadable file is a user error
        raise UserError(f"{p / 'posterior.nc'}: not a readable posterior ({type(exc).__name__})"
                        ) from None
    if "posterior" not in idata.groups() or "i_T" not in idata.posterior.data_vars:
        raise UserError(f"{p / 'posterior.nc'}: not a cembond calibration posterior")
    try:
        summary = pd.read_csv(p / "summary.csv", index_col=0)
    except Exception as exc:  # noqa: BLE001
        raise UserError(f"{p / 'summary.csv'}: not readable ({type(exc).__name__})") from None
    run = {}
    if (p / "run.json").is_file():
        try:
            run = json.loads((p / "run.json").read_text())
        except ValueError as exc:
            raise UserError(f"{p / 'run.json'}: not valid JSON ({exc})") from None
    diag = p / "diagnostics.txt"
    figs = {f: p / f for f in FIGURES if (p / f).is_file()}
    return RunFolder(p, idata, summary, run, diag.read_text() if diag.is_file() else None,
                     figs)


def data_checksum(idata) -> str:
    """SHA-256 of the data the model saw (observed_data and constant_data, sorted by name).

    It identifies the data of a run from posterior.nc alone, so it works on older folders.
    """
    h = hashlib.sha256()
    for group in ("observed_data", "constant_data"):
        ds = getattr(idata, group, None)
        if ds is None:
            continue
        for name in sorted(ds.data_vars):
            h.update(f"{group}/{name}".encode())
            h.update(np.ascontiguousarray(np.asarray(ds[name].values)).astype(str).tobytes()
                     if ds[name].dtype.kind in "OUS" else
                     np.ascontiguousarray(ds[name].values, dtype=float).tobytes())
    return h.hexdigest()
