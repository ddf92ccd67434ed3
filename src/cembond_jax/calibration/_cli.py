"""``cembond calibrate`` and ``cembond predict`` (issue 4). Heavy imports stay inside the
command bodies so that ``cembond --help`` does not start JAX."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Annotated

import typer

from .._cli_options import sampler_option
from .._cli_simulate import parse_times
from .._errors import UserError


def load_inputs(campaign, ic, strength, samples, config_path):
    """Read data and config (NumPy only): (ic, strength, metadata, config). Raises UserError."""
    from ._calibrate import load_config

    config = load_config(config_path) if config_path else {}
    n_opts = sum(x is not None for x in (campaign, samples)) + (ic is not None or
                                                               strength is not None)
    if n_opts > 1:
        raise UserError("give one data source: --campaign, --samples, or --ic/--strength")
    from .. import data as dmod

    for p in (campaign, ic, strength, samples):
        if p is not None and not Path(p).exists():
            raise UserError(f"{p}: no such file or folder")
    if campaign is not None:
        return (*_campaign_inputs(campaign), config)
    if samples is not None:
        T_C = config.get("campaign", {}).get("T_C")
        from ._calibrate import record_inputs

        sm = dmod.read_samples(samples)
        conv = dmod.convert_samples(sm, T_C=T_C)
        ict, st, meta = record_inputs(conv.ic, conv.strength, sm,
                                      T_C=20.0 if T_C is None else T_C)
        return ict, st, meta, config
    if strength is None:
        if ic is not None:
            raise UserError("--ic needs --strength: I_c(t) alone identifies only D/R^2 and "
                            "-ln(1-i_T)/t_T, not i_T and k (docs/calibration.md §4)")
        return (*_campaign_inputs(dmod.reference_campaign_path()), config)
    st = dmod.read_strength(strength)
    from ._calibrate import empty_ic

    ict = dmod.read_ic(ic) if ic is not None else empty_ic()
    return ict, st, {}, config


def _campaign_inputs(path):
    """A campaign's tables, raw records first (:func:`~._calibrate.record_inputs`)."""
    from ..data import read_campaign
    from ._calibrate import record_inputs

    camp = read_campaign(path)
    meta = dict(camp.metadata)
    if camp.samples is None:
        return camp.ic, camp.strength, meta
    ic, st, extra = record_inputs(camp.ic, camp.strength, camp.samples,
                                  mass_resolution_g=float(meta.get("mass_resolution_g", 0.01)),
                                  T_C=float(meta.get("T_C", 20)))
    return ic, st, {**meta, **extra}


@contextlib.contextmanager
def _recorded_warnings():
    """Collect the data warnings of a run (for run.json and the report), then pass them on
    to the CLI, which prints each as one ``warning:`` line."""
    import warnings

    from .._errors import DataWarning

    texts: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DataWarning)
        try:
            yield texts
        finally:
            texts += [str(w.message) for w in caught if issubclass(w.category, DataWarning)]
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def input_checksums(paths) -> dict:
    """SHA-256 of every input file (a folder: of each file in it), by path."""
    from .._outputs import sha256_file

    out = {}
    for p in map(Path, dict.fromkeys(map(str, paths))):
        files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
        for f in files:
            if f.is_file():
                out[str(f)] = sha256_file(f)
    return out


INPUT_OPTIONS = ("campaign", "ic", "strength", "samples", "config")
"""The data options of ``cembond calibrate``, recorded in run.json (``inputs``) so that the
run's data can be read again (``cembond compare``)."""


def recorded_inputs(**paths) -> dict:
    """run.json's ``inputs``: each data option's absolute path (None when not given) and the
    working folder the checksums' relative paths refer to."""
    import os

    out = {k: (None if paths.get(k) is None else os.path.abspath(paths[k]))
           for k in INPUT_OPTIONS}
    return {**out, "cwd": os.getcwd()}


def calibrate_cmd(
    campaign: str = typer.Option(None, "--campaign", help="Campaign folder (campaign.toml)."),
    ic: str = typer.Option(None, "--ic", help="I_c(t) CSV (ic_time format)."),
    strength: str = typer.Option(None, "--strength", help="Strength CSV (sigma vs I_c)."),
    samples: str = typer.Option(None, "--samples", help="Raw samples CSV (converted first)."),
    config: str = typer.Option(None, "--config", help="TOML config: [sampler] [model] "
                               "[campaign] [priors.<name>]."),
    chains: int = sampler_option("chains"),
    warmup: int = sampler_option("warmup"),
    draws: int = sampler_option("draws"),
    seed: int = sampler_option("seed"),
    solver: str = typer.Option(None, "--solver", help="exact (default) | diffrax (the "
                               "default under --diffusion clogging)"),
    law: str = typer.Option(None, "--law", help="Strength law: field (default, the exact "
                            "field average) | front (the paper's front law)."),
    surface: str = typer.Option(None, "--surface", help="Surface law: dirichlet (default, "
                                "the paper's law, per-series t_T_h) | flux (the flux law, "
                                "per-series h_mm_per_h; the onset follows)."),
    diffusion: str = typer.Option(None, "--diffusion", help="Diffusion law: constant "
                                  "(default) | clogging (pore clogging, D = D0 (1 - "
                                  "i/i_max)^m, shared i_max and m; solved by diffrax)."),
    chain_method: str = typer.Option(None, "--chain-method",
                                     help="auto | parallel | vectorized | sequential"),
    hierarchy: str = typer.Option(None, "--hierarchy", help="independent (default: free D, "
                                  "t_T per series) | conditions (D, t_T follow the drying "
                                  "map of each series' conditions, with series effects)."),
    d_law: str = typer.Option(None, "--d-law", help="D's temperature law under --hierarchy "
                              "conditions: vapour_pressure (default) | vapour | drive | "
                              "fixed."),
    bonds: str = typer.Option(None, "--bonds", help="shared (default: one i_T and one k) | "
                              "material (one i_T and one k per material; --hierarchy "
                              "conditions)."),
    figures: bool = typer.Option(True, "--figures/--no-figures", help="Write figures."),
    save_predictive: bool = typer.Option(
        False, "--save-predictive", help="Also store the pointwise log-likelihood (for "
        "az.loo) and posterior-predictive draws in posterior.nc (36 MB instead of 1 on the "
        "bundled campaign)."),
    out: str = typer.Option(..., "--out", help="Output folder (new, empty, or an earlier "
                            "calibrate output; written atomically)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an earlier output "
                                   "folder even if files in it changed (never a folder "
                                   "cembond did not write)."),
) -> None:
    """Bayesian calibration (NUTS) of i_T, D, t_T (or h, --surface flux), k (and sigma_L;
    i_max and m with --diffusion clogging) on drying + strength data.

    With no data option it calibrates the bundled synthetic reference campaign. Writes
    posterior.nc (ArviZ), summary.csv, diagnostics.txt, run.json and figures into --out.
    """
    import os

    os.environ.setdefault("EQX_ON_ERROR", "nan")
    from .._outputs import OutputPlan
    from ._calibrate import run_config

    inputs = [campaign, ic, strength, samples, config]
    if not any(x is not None for x in (campaign, ic, strength, samples)):
        from ..data import reference_campaign_path

        inputs.append(reference_campaign_path())
    plan = OutputPlan("calibrate", overwrite=overwrite, inputs=inputs)
    out_dir = plan.folder(out, "--out")
    with _recorded_warnings() as data_warnings:
        ic_t, st_t, meta, cfg = load_inputs(campaign, ic, strength, samples, config)
        rc = run_config(cfg, chains=chains, warmup=warmup, draws=draws, seed=seed,
                        solver=solver, law=law, surface=surface, diffusion=diffusion,
                        chain_method=chain_method,
                        hierarchy=hierarchy, d_law=d_law, bonds=bonds)
        # JAX's CPU device count must be set before the backend starts (first computation).
        from ._runner import configure_devices

        configure_devices(rc.chains, rc.solver)
        from ._calibrate import calibrate, write_outputs

        # the predictive draws are always made (the misfit checks keep their ranks); they
        # are written to posterior.nc only with --save-predictive
        cal = calibrate(ic_t, st_t, metadata=meta, config=cfg, run=rc)
    cal.attrs["data_warnings"] = data_warnings
    cal.attrs["input_checksums"] = input_checksums(
        [p for p in inputs if p is not None] + list(meta.get("files", {}).values()))
    cal.attrs["inputs"] = recorded_inputs(campaign=campaign, ic=ic, strength=strength,
                                          samples=samples, config=config)
    write_outputs(cal, out_dir, figures=figures, plan=plan, save_predictive=save_predictive)
    n = cal.numbers
    print(
        f"wrote {out}: {len(cal.summary)} parameters, {n['divergences']} divergences, "
        f"max R-hat {n['max_r_hat']:.3f}, min ESS bulk {n['min_ess_bulk']:.0f}, "
        f"{n['wall_s']:.1f} s"
        + (" (SYNTHETIC data)" if cal.idata.posterior.attrs.get("synthetic") else ""),
        file=sys.stderr,
    )
    if "WARNING" in cal.diagnostics:
        print(f"warning: see {Path(out) / 'diagnostics.txt'}", file=sys.stderr)


def predict_cmd(
    posterior: str = typer.Option(..., "--posterior", help="posterior.nc of a calibration."),
    times: str = typer.Option("0:18:200", "--times",
                              help="Times (h): 'a,b,c' or an even grid 'start:stop:n'."),
    profile_times: str = typer.Option(None, "--profile-times",
                                      help="Times (h) of the profiles i_c(r)."),
    condition: Annotated[list[str] | None, typer.Option(
        "--condition", help="A new, undried series (conditions hierarchy only): "
        "'T_C=30,RH=0.3,w_L=0.05,material=sand' (flow, R_mm and T_C, RH default to the "
        "map's reference); repeat for several. Its bands include the between-series "
        "spread.")] = None,
    conditions: str = typer.Option(None, "--conditions", help="CSV of new series' "
                                   "conditions, one per row (columns: T_C, RH, flow, w_L, "
                                   "R_mm, material; missing columns default as for "
                                   "--condition)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the new series' effects."),
    figures: bool = typer.Option(True, "--figures/--no-figures", help="Write figures."),
    out: str = typer.Option(..., "--out", help="Output CSV of the time bands."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing files that "
                                   "cembond did not write."),
) -> None:
    """Posterior bands (median, 50/90/95 %) of I_c(t), sigma(t) and r_T(t), sigma(I_c), i_c(r).

    Writes OUT (series,t_h,quantity,median,lo50,hi50,lo90,hi90,lo95,hi95), OUT_sigma_vs_Ic.csv,
    OUT_profiles.csv (with --profile-times) and OUT_bands.png.
    """
    t = parse_times(times, "--times")
    pt = parse_times(profile_times, "--profile-times") if profile_times else None
    from .._outputs import OutputPlan

    plan = OutputPlan("predict", overwrite=overwrite, inputs=[posterior])
    out_p = plan.file(out, "--out")
    from ._predict import load_posterior, prediction_names, write_predictions

    names = prediction_names(out_p)
    plan.file(names["sigma"], "--out (sigma table)")
    if pt is not None:
        plan.file(names["profiles"], "--out (profiles)")
    if figures:
        plan.file(names["figure"], "--out (figure)", suffixes=(".png",))

    post = load_posterior(posterior)
    if condition or conditions:
        post = _new_series(post, condition or [], conditions, seed)
    paths = write_predictions(post, t, out_p, profile_times=pt, figures=figures, plan=plan)
    print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)


def _new_series(post, condition: list[str], csv_path, seed: int):
    """The posterior of new series at the given conditions (eq. H4); warns for a condition
    outside the calibrated range."""
    import warnings

    from .._errors import DataWarning
    from ._hierarchy import (
        condition_defaults,
        new_series_posterior,
        outside_calibrated,
        parse_condition,
    )

    hier, defaults = condition_defaults(post)
    mats = hier["materials"]
    rows = [parse_condition(c, defaults=defaults, materials=mats, where=f"--condition {c!r}")
            for c in condition]
    if csv_path is not None:
        rows += _condition_rows(csv_path, defaults, mats)
    from ._hierarchy import condition_label

    for c in rows:
        far = outside_calibrated(post, c)
        if far:
            warnings.warn(f"{condition_label(c)}: outside the calibrated conditions: "
                          + ", ".join(far) + " (an extrapolation of the map)", DataWarning,
                          stacklevel=2)
    return new_series_posterior(post, rows, seed=seed)


def _condition_rows(path, defaults: dict, materials) -> list[dict]:
    """The rows of a conditions CSV (``#`` comment lines allowed), each checked."""
    import csv

    from ._hierarchy import check_condition

    p = Path(path)
    if not p.is_file():
        raise UserError(f"{path}: no such file")
    numbered = [(i, ln) for i, ln in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader([ln for _, ln in numbered])
    rows = []
    for (line, _), r in zip(numbered[1:], reader, strict=False):
        row = {**defaults, **{k.strip(): (v or "").strip() for k, v in r.items()
                              if k is not None}}
        rows.append(check_condition(row, materials=materials, where=f"{path}: line {line}"))
    if not rows:
        raise UserError(f"{path}: no conditions")
    return rows


def compare_cmd(
    runs: Annotated[list[str], typer.Argument(
        metavar="RUN...", help="calibrate output folders (at least 2), on the same data.")],
    out: str = typer.Option(..., "--out", help="Output CSV (one row per model); the figure "
                            "goes beside it with the suffix .png."),
    kfold: str = typer.Option("auto", "--kfold", help="Grouped K-fold by series (one "
                              "calibration per series and run): auto (when some PSIS Pareto "
                              "k is above ArviZ's threshold) | never | always."),
    names: str = typer.Option(None, "--names", help="Model names, comma-separated (default: "
                              "the run folders' names)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the mode-weight resampling and the "
                             "K-fold prior draws."),
    figures: bool = typer.Option(True, "--figures/--no-figures", help="Write the figure."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing files that "
                                   "cembond did not write."),
) -> None:
    """Compare calibrations of the same data by PSIS-LOO (or K-fold by series) elpd.

    elpd, se, delta elpd, se(delta), stacking weights and Pareto k counts
    (docs/calibration.md, "Model comparison").

    Writes OUT (name,elpd,se,d_elpd,d_se,weight,p_loo,n_units,k_le_0.5,k_0.5_0.7,k_0.7_1,
    k_gt_1,good_k,k_high,method,loglik,run) and OUT with the suffix .png; prints one line
    per model.
    """
    import os

    os.environ.setdefault("EQX_ON_ERROR", "nan")
    from .._outputs import OutputPlan
    from ._compare import KFOLD_MODES

    if kfold not in KFOLD_MODES:
        raise UserError(f"--kfold must be one of {', '.join(KFOLD_MODES)}, got {kfold!r}")
    if len(runs) < 2:
        raise UserError(f"compare needs at least 2 runs, got {len(runs)}")
    plan = OutputPlan("compare", overwrite=overwrite, inputs=runs)
    out_p = plan.file(out, "--out")
    if figures:
        plan.file(out_p.with_suffix(".png"), "--out (figure)", suffixes=(".png",))
    if kfold != "never":  # refits: parallel chains need their CPU devices before JAX starts
        from ._runner import configure_devices

        configure_devices(_max_chains(runs))
    from ._compare import compare_runs, comparison_lines, write_comparison

    cmp = compare_runs(runs, names=None if names is None else
                       [n.strip() for n in names.split(",")], kfold=kfold, seed=seed,
                       log=lambda m: print(m, file=sys.stderr))
    paths = write_comparison(cmp, out_p, figure=figures, plan=plan)
    for line in comparison_lines(cmp):
        print(line)
    print(f"method: {cmp.note}" + (" (SYNTHETIC data)" if cmp.synthetic else ""),
          file=sys.stderr)
    print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)


def _max_chains(runs) -> int:
    """The most chains any of the runs used (run.json; 1 when unreadable)."""
    import json

    n = 1
    for r in runs:
        with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
            n = max(n, int(json.loads((Path(r) / "run.json").read_text())["chains"]))
    return n


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate_cmd)
    app.command("predict")(predict_cmd)
    app.command("compare")(compare_cmd)
