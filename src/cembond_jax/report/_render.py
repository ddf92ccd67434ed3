"""Build report.html from a calibration folder: context from the files, jinja2 template."""

from __future__ import annotations

import datetime
import math
import platform
import shlex
import sys
from pathlib import Path

import numpy as np

from ._checks import misfit_rows, sampler_verdicts
from ._figures import (
    png_data_uri,
    prediction_bands_figure,
    prior_posterior_figure,
    prior_table,
)
from ._run import FIGURES, RunFolder, data_checksum, read_run

REPORT_NAME = "report.html"
NOT_RECORDED = "not recorded"
_EXTRA_VERSIONS = ("numpy", "scipy", "matplotlib", "equinox", "optax", "h5netcdf", "jinja2")


def provenance() -> dict:
    """What reproduces a run beyond its config and seed: the command line, Python, the
    platform and the versions of the other packages (stored in run.json by write_outputs)."""
    import importlib.metadata as md

    argv = list(sys.argv)
    prog = Path(argv[0]).name if argv else ""
    command = (shlex.join(["cembond", *argv[1:]]) if prog == "cembond"
               else f"Python API (process: {shlex.join(argv)})")
    versions = {}
    for pkg in _EXTRA_VERSIONS:
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            versions[pkg] = "unknown"
    return {"command": command, "python": platform.python_version(),
            "platform": platform.platform(), "versions": versions}


def _fmt(x, digits: int = 4) -> str:
    if x is None:
        return NOT_RECORDED
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.{digits}g}"
    return str(x)


def _data_summary(rf: RunFolder) -> dict:
    a = rf.attrs
    cd = getattr(rf.idata, "constant_data", None)
    series = [str(s) for s in rf.idata.posterior["D_mm2_per_h"].coords["series"].values]

    def counts(var):
        if cd is None or var not in cd.data_vars:
            return None
        v = np.asarray(cd[var].values).astype(str)
        return {s: int(np.sum(v == s)) for s in series}

    n_ic, n_st = counts("ic_series"), counts("strength_series")
    rows = [{"series": s,
             "n_ic": NOT_RECORDED if n_ic is None else n_ic[s],
             "n_st": NOT_RECORDED if n_st is None else n_st[s]} for s in series]
    warnings = list(a.get("data_warnings", []))
    for r in rows:
        if isinstance(r["n_ic"], int) and 0 < r["n_ic"] < 3:
            warnings.append(f"series {r['series']}: only {r['n_ic']} I_c(t) points")
        if r["n_ic"] == 0:
            warnings.append(f"series {r['series']}: no I_c(t) table (strength samples only)")
        if r["n_st"] == 0:
            warnings.append(f"series {r['series']}: no strength samples")
    floor = a.get("ic_sd_floor")
    conditions = [
        ("campaign", a.get("campaign") or NOT_RECORDED),
        ("sample radius R (mm)", _fmt(a.get("R_mm"))),
        ("temperature (°C)", _fmt(a.get("T_C"))),
        ("relative humidity", _fmt(a.get("RH"))),
        ("strength unit", a.get("strength_unit", NOT_RECORDED)),
        ("I_c of strength samples observed", _fmt(a.get("n_sample_ic_observed"))),
        ("I_c standard-error floor", ", ".join(f"{k} {v:.3g}" for k, v in floor.items())
         if isinstance(floor, dict) else _fmt(floor)),
    ]
    return {"rows": rows, "conditions": conditions, "warnings": warnings,
            "n_ic": sum(n_ic.values()) if n_ic else NOT_RECORDED,
            "n_st": sum(n_st.values()) if n_st else NOT_RECORDED}


def _parameter_rows(rf: RunFolder, priors: dict) -> list[dict]:
    rows = []
    for name, r in rf.summary.iterrows():
        base = str(name).split("[")[0]
        p = priors.get(base)
        rows.append({"name": name, "prior": p.describe() if p is not None else NOT_RECORDED,
                     **{k: _fmt(float(r[k])) if k in r else NOT_RECORDED
                        for k in ("mean", "sd", "hdi_5%", "hdi_95%", "r_hat", "ess_bulk")}})
    return rows


def _provenance_rows(rf: RunFolder) -> list[tuple[str, str]]:
    a = rf.attrs
    prov = a.get("provenance") or {}
    versions = {**a.get("versions", {}), **prov.get("versions", {})}
    rc = a.get("run_config")
    cfg = a.get("config")
    return [
        ("command line", prov.get("command", NOT_RECORDED)),
        ("created", a.get("created", NOT_RECORDED)),
        ("seed", _fmt(a.get("seed"))),
        ("sampler", NOT_RECORDED if rc is None else
         ", ".join(f"{k}={v}" for k, v in rc.items())),
        ("config (TOML sections)", NOT_RECORDED if cfg is None else (
            ", ".join(f"[{k}] {v}" for k, v in cfg.items()) or "none (defaults)")),
        ("package versions", ", ".join(f"{k} {v}" for k, v in versions.items())
         or NOT_RECORDED),
        ("Python / platform", NOT_RECORDED if not prov else
         f"{prov.get('python')} on {prov.get('platform')}"),
        ("data checksum (SHA-256 of posterior.nc's observed and constant data)",
         data_checksum(rf.idata)),
        ("input file checksums", ", ".join(f"{k} {v}" for k, v in
                                           a.get("input_checksums", {}).items())
         or NOT_RECORDED),
        ("run folder", str(rf.path)),
    ]


def _depth_saturated(idata, attrs) -> int | None:
    """The tree-depth saturation count from the draws' leapfrog steps: ``run.json``'s own
    count was always 0 before 2026-12-25 (docs/calibration.md §5), so an older folder's is
    recounted here; ``None`` where the steps or the depth limit are not recorded."""
    st = getattr(idata, "sample_stats", None)
    limit = (attrs.get("run_config") or {}).get("max_tree_depth")
    if st is None or "n_steps" not in st.data_vars or limit is None:
        return None
    from ..calibration.internal import depth_saturated

    return depth_saturated(st["n_steps"].values, limit)


def report_context(rf: RunFolder, *, bands: bool = True) -> dict:
    """Everything the template shows, computed from the run folder's files."""
    a = rf.attrs
    priors = prior_table(a.get("priors"))
    nums = dict(a.get("diagnostics") or {})
    stored = nums.get("tree_depth_saturated")
    recount = _depth_saturated(rf.idata, a)
    if recount is not None:
        nums["tree_depth_saturated"] = recount
    figures = [{"id": f.removesuffix(".png"), "caption": cap,
                "src": png_data_uri(rf.figures[f]) if f in rf.figures else None}
               for f, cap in FIGURES.items()]
    prior_fig = png_data_uri(prior_posterior_figure(rf.idata, priors, rf.synthetic))
    n_band = 400
    band_fig = png_data_uri(prediction_bands_figure(rf.idata, n_band)) if bands else None
    verdicts = sampler_verdicts(nums)
    if recount is not None and stored is not None and stored != recount:
        for v in verdicts:  # diagnostics.txt, shown below, says otherwise
            if v["name"] == "tree depth saturated":
                v["text"] += (f" (recounted from the draws; diagnostics.txt's {stored} comes "
                              "from the count used before 2026-12-25, which missed them)")
    misfit = misfit_rows(rf.idata)
    return {
        "title": f"cembond calibration: {a.get('campaign') or rf.path.name}",
        "synthetic": rf.synthetic,
        "generated": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "data": _data_summary(rf),
        "priors_recorded": bool(priors),
        "prior_fig": prior_fig,
        "parameters": _parameter_rows(rf, priors),
        "verdicts": verdicts,
        "sampler_ok": all(v["status"] == "ok" for v in verdicts),
        "diagnostics_text": rf.diagnostics_text,
        "fit_figures": [f for f in figures if f["id"].startswith("fit_")],
        "sampler_figures": [f for f in figures if not f["id"].startswith("fit_")],
        "misfit": misfit,
        "band_fig": band_fig,
        "band_draws": min(n_band, rf.idata.posterior.sizes["chain"]
                          * rf.idata.posterior.sizes["draw"]),
        "provenance": _provenance_rows(rf),
        "not_recorded": NOT_RECORDED,
    }


def _environment():
    import jinja2

    return jinja2.Environment(
        loader=jinja2.PackageLoader("cembond_jax.report", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def render_report(rf: RunFolder, **kw) -> str:
    """The report's HTML text (one self-contained page)."""
    return _environment().get_template("report.html.j2").render(
        **report_context(rf, **kw))


def write_report_or_warn(run_dir) -> Path | None:
    """:func:`write_report` for ``cembond calibrate``: a failure warns instead of raising,
    so that a report problem never costs the calibration it describes."""
    import warnings

    try:  # into the folder being written: its marker is made after this
        return write_report(run_dir, out=Path(run_dir) / REPORT_NAME)
    except Exception as exc:  # noqa: BLE001 - the run's other files are what matter
        warnings.warn(f"report.html not written ({type(exc).__name__}: {exc}); rebuild it "
                      "with: cembond report RUN_DIR", RuntimeWarning, stacklevel=2)
        return None


def write_report(run_dir, out=None, *, overwrite: bool = False) -> Path:
    """Read the calibration folder ``run_dir`` and write its report (default
    ``run_dir/report.html``, atomically). Raises :class:`UserError` on a folder that is
    not a run, before anything is written.

    Into the run folder the report goes under the output policy
    (:func:`cembond_jax._outputs.update_output_file`: the folder's marker is kept true); an
    explicit ``out`` path is written as given.
    """
    from .._io import atomic_write_text
    from .._outputs import update_output_file

    rf = read_run(run_dir)
    html = render_report(rf)
    if out is not None:
        atomic_write_text(out, html)
        return Path(out)
    return update_output_file(rf.path, REPORT_NAME,
                              lambda tmp: tmp.write_text(html, encoding="utf-8"),
                              overwrite=overwrite)
