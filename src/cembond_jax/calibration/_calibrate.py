"""One call from data tables to a calibrated posterior, and the output folder.

TOML config (all sections optional; unknown sections or keys are errors)::

    [sampler]   chains, warmup, draws, seed, target_accept, max_tree_depth, dense_mass,
                chain_method ("auto" | "parallel" | "vectorized" | "sequential"),
                init_candidates, init_steps, init_mass ("curvature": NUTS's first
                inverse mass matrix from the potential's curvature at the best start,
                the default; "identity": numpyro's unit matrix)
    [model]     n_nodes, smoothing, solver ("exact" | "diffrax"), law ("field" |
                "front": the strength law, cembond_jax.STRENGTH_LAWS), surface
                ("dirichlet" | "flux": the surface law, eq. K2 with t_T_h or eq. K8 with
                h_mm_per_h), diffusion ("constant" | "clogging": constant D, eq. K1, or
                pore clogging, eq. K11, with shared i_max and m; solved by diffrax, the
                default solver then), rtol, atol,
                clock_nodes (Gauss–Hermite nodes of the sample clocks, 1: none),
                clock_refine (parts per gap between the clock nodes of the curves; 0,
                the default: from the clock spread at the start, nodes at most 0.09
                apart in ln t),
                outliers (true/false: the outlier component of the strength),
                rounding_components (1-8: components of each weighing's rounding error
                in a sample's measured I_c, eq. L7; 1, the default: one Gaussian of the
                same variance),
                sample_ic_sd (sd of one strength sample's measured I_c),
                ic_sd_floor (floor of the I_c standard errors; default from the balance
                resolution of the campaign's samples),
                sample_ic ("auto" | "all" | "none": which measured I_c of strength
                samples are observed; "auto" avoids counting the weighings behind an
                I_c table twice, see prepare_data),
                hierarchy ("independent" | "conditions": free D, t_T per series, or the
                drying map of each series' conditions with series effects, eqs. H1-H3),
                d_law (D's temperature law under "conditions": "vapour_pressure"
                (default, eq. D8) | "vapour" | "drive" | "fixed"), size_exponent
                (true: sample the exponent of R in eq. H2), bonds ("shared" |
                "material": one i_T and one k per material under "conditions", eq. H5)
    [campaign]  R_mm, T_C, RH, d_min_mm, d_max_mm, z, phi, friction_deg, gamma, theta_deg
    [priors.<name>]  see cembond_jax.calibration._priors
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import math
import time
from pathlib import Path

import numpy as np

from .._errors import UserError
from ..data import CAMPAIGN_CHECKS
from ._model import ModelData, prepare_data
from ._priors import build_priors
from ._runner import FIELD_CHECKS, RunConfig, real_in

MODEL_CHECKS = {
    "sample_ic_sd": real_in(0.0, 1.0, lo_open=True, hi_open=True),
    "ic_sd_floor": real_in(0.0, 1.0, hi_open=True),
    "sample_ic": ((lambda v: v in ("auto", "all", "none")), "one of auto, all, none"),
}
CONFIG_CHECKS = {
    "sampler": {k: FIELD_CHECKS[k] for k in (
        "chains", "warmup", "draws", "seed", "target_accept", "max_tree_depth", "dense_mass",
        "chain_method", "init_candidates", "init_steps", "init_mass")},
    "model": {**{k: FIELD_CHECKS[k] for k in ("n_nodes", "smoothing", "solver", "law",
                                                "surface", "diffusion", "rtol", "atol",
                                                "clock_nodes", "clock_refine",
                                                "outliers", "rounding_components",
                                                "hierarchy", "d_law",
                                                "size_exponent", "bonds")},
              **MODEL_CHECKS},
    "campaign": CAMPAIGN_CHECKS,
    "priors": None,
}
"""Every config key and what its value must be, ``(check, what)``: the sampler and model
keys are :class:`RunConfig` fields (one table, :data:`~._runner.FIELD_CHECKS`), the
campaign keys the physical ranges of :data:`cembond_jax.data.CAMPAIGN_CHECKS`."""
CONFIG_KEYS = {sec: (None if v is None else set(v)) for sec, v in CONFIG_CHECKS.items()}


def load_config(path) -> dict:
    """Read and check a TOML config (see the module docstring)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: " + ("is not a regular file" if p.exists() else
                                    "no such config file"))
    if p.stat().st_size > 1 << 20:
        raise UserError(f"{p}: over 1 MiB: not a config file")
    try:
        cfg = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{p}: not valid TOML ({str(exc).splitlines()[0]})") from None
    check_config(cfg, str(p))
    return cfg


def check_config(cfg: dict, where: str = "config") -> None:
    """Every section, key and value of a config (see the module docstring)."""
    for sec, val in cfg.items():
        if sec not in CONFIG_CHECKS:
            raise UserError(f"{where}: unknown section [{sec}] "
                            f"(known: {', '.join(CONFIG_CHECKS)})")
        if not isinstance(val, dict):
            raise UserError(f"{where}: [{sec}] must be a table")
        checks = CONFIG_CHECKS[sec]
        if checks is None:
            continue
        for k, v in val.items():
            if k not in checks:
                raise UserError(f"{where}: unknown key {k!r} in [{sec}] "
                                f"(known: {', '.join(sorted(checks))})")
            ok, what = checks[k]
            if not ok(v):
                raise UserError(f"{where}: [{sec}] {k} must be {what}, got {v!r}")
    camp = cfg.get("campaign", {})
    if camp.get("d_min_mm", 0) > camp.get("d_max_mm", math.inf):
        raise UserError(f"{where}: [campaign] d_min_mm = {camp['d_min_mm']} must not exceed "
                        f"d_max_mm = {camp['d_max_mm']}")


_OPTION = {"chains": "--chains", "warmup": "--warmup", "draws": "--draws", "seed": "--seed",
           "solver": "--solver", "law": "--law", "surface": "--surface",
           "diffusion": "--diffusion",
           "chain_method": "--chain-method", "hierarchy": "--hierarchy", "d_law": "--d-law",
           "bonds": "--bonds"}


def clock_lines(idata, run: RunConfig) -> list[str]:
    """A ``diagnostics.txt`` line when the posterior's clock spread needs finer clock nodes
    than the run used (``clock_refine`` was chosen from the start, eq. L1)."""
    from ._likelihood import CLOCK_GAP_MAX, clock_refinement

    if run.clock_nodes <= 1 or "clock_sd" not in idata.posterior:
        return []
    tau = float(np.median(idata.posterior["clock_sd"].values))
    need = clock_refinement(tau, run.clock_nodes)
    if need <= run.clock_refine:
        return []
    return [f"clock nodes: the posterior clock_sd {tau:.3g} puts the clock curves' nodes more "
            f"than {CLOCK_GAP_MAX} apart in ln t (clock_refine {run.clock_refine}); rerun with "
            f"[model] clock_refine = {need} (docs/calibration.md §1, eq. L1)"]


def run_config(cfg: dict, **overrides) -> RunConfig:
    """RunConfig from the config's [sampler] and [model] (explicit ``overrides`` win).

    The config's own values are checked even where an override replaces them, and each
    override is checked like the config value it replaces (its message names the option).
    A diffusion law that only diffrax solves (pore clogging, eq. K11) makes ``diffrax`` the
    default solver; ``exact`` with it is an error.
    """
    check_config(cfg)
    kw = {}
    for sec in ("sampler", "model"):
        for k, v in cfg.get(sec, {}).items():
            if k not in MODEL_CHECKS:
                kw[k] = v
    for k, v in overrides.items():
        if v is None:
            continue
        ok, what = FIELD_CHECKS[k]
        if not ok(v):
            raise UserError(f"{_OPTION.get(k, k)} must be {what}, got {v!r}")
        kw[k] = v
    if kw.get("diffusion", "constant") != "constant":
        from .._cli_simulate import check_diffusion

        kw["solver"] = check_diffusion(kw["diffusion"], kw.get("solver"))
    try:
        return RunConfig(**kw)
    except UserError as exc:
        raise UserError(f"config: {exc}") from None


def sigma_L_center(meta: dict) -> float | None:
    """Micromechanical σ^Y_L (kPa) of the campaign's grains (eq. U3), or None without them."""
    from .._params import Grains, Packing
    from ..physics import sigma_L_kPa

    dmin, dmax = meta.get("d_min_mm"), meta.get("d_max_mm")
    if dmin is None and dmax is None:
        return None
    dmin = float(dmin if dmin is not None else dmax)
    dmax = float(dmax if dmax is not None else dmin)
    grains = Grains.single(dmin) if math.isclose(dmin, dmax) else Grains.sieve(dmin, dmax)
    pk = {k: float(meta[k]) for k in ("z", "phi", "friction_deg", "gamma", "theta_deg")
          if k in meta}
    return float(sigma_L_kPa(Packing(grains=grains, **pk)))


def warn_disjoint(ic, strength) -> None:
    """Warn when the I_c and strength tables share no series: nothing ties them together."""
    import warnings

    from .._errors import DataWarning

    a, b = set(np.asarray(ic.series).tolist()), set(np.asarray(strength.series).tolist())
    if a and b and not a & b:
        warnings.warn(
            f"the I_c table ({', '.join(sorted(a))}) and the strength table "
            f"({', '.join(sorted(b))}) have no series in common: each series is then "
            "calibrated on one kind of data only; check the series names", DataWarning,
            stacklevel=3)


def empty_ic():
    """An I_c table without rows."""
    from ..data import IcTable

    e = np.zeros(0)
    return IcTable(e, e, e, e, np.zeros(0, dtype=str))


def record_inputs(ic, strength, samples, *, mass_resolution_g: float = 0.01,
                  T_C: float = 20.0):
    """The tables to calibrate on when raw sample records exist: ``(ic, strength, meta)``.

    Raw records first (issue 16): when the strength table holds one row per raw sample,
    each with its drying time and measured I_c (what :func:`~cembond_jax.data.
    convert_samples` makes), the calibration uses those records and not the
    replicate-mean I_c table made from the same weighings — nothing lost, nothing counted
    twice. ``meta`` carries ``records`` and the per-series resolution floor
    (:func:`~._model.resolution_floor`).
    """
    from ._model import resolution_floor

    meta = {"ic_sd_floor": resolution_floor(samples, mass_resolution_g, T_C)}
    per_sample = (len(strength) == len(samples) and bool(np.all(np.isfinite(strength.t_h)))
                  and bool(np.all(np.isfinite(strength.I_c)))
                  and bool(np.all(np.asarray(strength.n) == 1)))
    if not per_sample:
        return ic, strength, {**meta, "records": "tables"}
    return empty_ic(), strength, {**meta, "records": "samples"}


@dataclasses.dataclass
class Calibration:
    idata: object
    summary: object  # pandas DataFrame
    diagnostics: str
    numbers: dict
    result: object  # RunResult
    data: ModelData
    priors: dict
    attrs: dict


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for pkg in ("jax", "numpyro", "arviz", "diffrax", "cembond_jax"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


def model_inputs(ic, strength, *, metadata: dict | None = None, config: dict | None = None,
                 surface: str | None = None, hierarchy: str | None = None,
                 diffusion: str | None = None):
    """The model's data and priors from the tables, the campaign metadata and the config:
    ``(ModelData, priors, metadata with the config's [campaign], σ_L prior centre or None)``.

    ``surface`` (a key of :data:`~._model.SURFACE_SITES`; default the config's ``[model]
    surface``, else ``"dirichlet"``) picks the per-series surface prior (``t_T_h`` or
    ``h_mm_per_h``); pass the run's ``RunConfig.surface`` when an option overrode it.
    ``diffusion`` likewise (default the config's ``[model] diffusion``; ``"clogging"`` adds
    the priors of ``i_max`` and ``m``, eq. K11). ``hierarchy`` likewise (default the
    config's ``[model] hierarchy``): under
    ``"conditions"`` the data carry each series' conditions (``ModelData.conditions``,
    from the campaign's ``[series.X]`` tables, ``data.series_conditions``).

    The one place that turns a run's inputs into what the model sees, so that a later
    recompute (:func:`~._compare.pointwise_loglik`) sees exactly what the calibration saw.
    """
    config = dict(config or {})
    check_config(config)
    meta = {**(metadata or {}), **config.get("campaign", {})}
    center = sigma_L_center(meta) if strength.unit == "kPa" else None
    mcfg = config.get("model", {})
    surface = surface or mcfg.get("surface", "dirichlet")
    hierarchy = hierarchy or mcfg.get("hierarchy", "independent")
    diffusion = diffusion or mcfg.get("diffusion", "constant")
    priors = build_priors(config.get("priors"), center, surface, hierarchy, diffusion)
    warn_disjoint(ic, strength)
    floor = mcfg.get("ic_sd_floor", meta.get("ic_sd_floor"))
    data = prepare_data(ic, strength, R_mm=float(meta.get("R_mm", 12.5)),
                        sample_ic_sd=mcfg.get("sample_ic_sd"), ic_sd_floor=floor,
                        sample_ic=mcfg.get("sample_ic", "auto"))
    if hierarchy == "conditions":
        from ..data import series_conditions
        from ._hierarchy import conditions_for

        cond = conditions_for(data.series, series_conditions(meta, data.series),
                              R_ref=data.R_mm, where=str(meta.get("name") or "campaign"))
        data = dataclasses.replace(data, conditions=cond)
    return data, priors, meta, center


def calibrate(ic, strength, *, metadata: dict | None = None, config: dict | None = None,
              run: RunConfig | None = None, predictive: bool = True) -> Calibration:
    """Calibrate the model on I_c(t) and strength tables; returns posterior + diagnostics.

    ``config`` is a TOML config as a dict (module docstring); ``run`` the sampler and model
    options. Without ``run`` they come from the config's ``[sampler]`` and ``[model]``
    (:func:`run_config`); with it, ``run`` is used as given and those config keys are not
    read again (build it with ``run_config(config, **overrides)`` to honour them; the
    ``[model]`` keys of the data — ``sample_ic_sd``, ``ic_sd_floor``, ``sample_ic`` — and
    ``[campaign]`` and ``[priors]`` always come from ``config``).

    ``predictive=False`` skips the pointwise log-likelihood and posterior-predictive groups
    (one compiled program less). With them, each observation's rank among its predictive
    draws is kept in ``constant_data`` (:func:`~._arviz.add_predictive_ranks`), so the
    misfit checks survive a ``posterior.nc`` written without the groups (the CLI's default;
    ``--save-predictive`` writes them).
    """
    import jax

    from ._arviz import (
        add_outlier_prob,
        add_predictive_ranks,
        build_idata,
        diagnostics_text,
        outlier_lines,
        summary_frame,
    )
    from ._runner import run_nuts

    config = dict(config or {})
    run = run or run_config(config)
    data, priors, meta, center = model_inputs(ic, strength, metadata=metadata, config=config,
                                              surface=run.surface, hierarchy=run.hierarchy,
                                              diffusion=run.diffusion)
    mcfg = config.get("model", {})
    floor = mcfg.get("ic_sd_floor", meta.get("ic_sd_floor"))
    res = run_nuts(data, priors, run)
    run = res.cfg  # as run: clock_refine made concrete

    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in res.samples.items()}
    kw = run.model_kwargs()
    t_post = time.perf_counter()
    ll, pp, outlier_prob = (
        _loglik_and_predictive(data, priors, kw, flat, jax.random.PRNGKey(run.seed + 1))
        if predictive else ({}, {}, None))
    C, Dn = run.chains, run.draws
    ll = {k: np.asarray(v).reshape((C, Dn) + np.shape(v)[1:]) for k, v in ll.items()}
    pp = {k: np.asarray(v).reshape((C, Dn) + np.shape(v)[1:]) for k, v in pp.items()}

    attrs = {
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "campaign": str(meta.get("name", "")),
        "synthetic": bool(meta.get("synthetic", False)),
        "R_mm": data.R_mm,
        **{k: float(meta[k]) for k in ("T_C", "RH") if meta.get(k) is not None},
        "series": list(data.series),
        "strength_unit": data.unit,
        "n_nodes": run.n_nodes,
        "smoothing": float(run.smoothing),
        "solver": run.solver,
        "law": run.law,
        "surface": run.surface,
        "diffusion": run.diffusion,
        "hierarchy": run.hierarchy,
        **({"d_law": run.d_law, "size_exponent": run.size_exponent, "bonds": run.bonds,
            "conditions": data.conditions.to_dict()} if data.conditions is not None else {}),
        "seed": run.seed,
        "chains": run.chains,
        "warmup": run.warmup,
        "draws": run.draws,
        "chain_method": res.chain_method,
        "sigma_L_prior_center_kPa": float("nan") if center is None else center,
        "sample_ic_sd": "sigma_Ic" if data.sample_ic_sd is None else data.sample_ic_sd,
        "clock_nodes": run.clock_nodes,
        "clock_refine": run.clock_refine,
        "outliers": run.outliers,
        "rounding_components": run.rounding_components,
        "records": str(meta.get("records", "tables")),
        "ic_sd_floor": floor if floor is not None else 0.0,
        "sample_ic": mcfg.get("sample_ic", "auto"),
        "n_sample_ic_observed": int(data.st_ic_rows.size),
        "run_config": dataclasses.asdict(run),
        "config": config,
        "priors": {k: p.to_dict() for k, p in priors.items()},
        "versions": _versions(),
        "wall_s": res.wall_s,
        "init_s": res.init_s,
    }
    idata = build_idata(res, log_lik=ll, post_pred=pp, attrs=attrs)
    add_predictive_ranks(idata)
    if outlier_prob is not None and kw.get("outliers", True):
        add_outlier_prob(idata, np.asarray(outlier_prob))
    summary = summary_frame(idata)
    attrs["postprocess_s"] = time.perf_counter() - t_post
    text, nums = diagnostics_text(idata, summary, wall_s=res.wall_s,
                                  chain_method=res.chain_method, cfg=run)
    fit, fit_nums = fit_lines(idata)
    fit += clock_lines(idata, run)
    from ._clock_check import clock_curve_lines

    fit += clock_curve_lines(idata, run, data)
    text += "\n" + "\n".join(fit + [""] + outlier_lines(idata)) + "\n"
    nums.update(fit_nums)
    return Calibration(idata, summary, text, nums, res, data, priors, attrs)


def fit_lines(idata) -> tuple[list[str], dict]:
    """Posterior predictive checks for diagnostics.txt: per observed site and series, the
    observations outside their 90 % and 99 % predictive intervals against the share
    expected by chance (report.misfit_rows), with advice when the model does not fit."""
    from ..report import misfit_rows

    rows = misfit_rows(idata)
    if not rows:
        return ["posterior predictive checks: not computed (no predictive pass)"], {}
    lines = ["posterior predictive checks (observations outside their predictive interval; "
             "expected share in brackets):"]
    worst = []
    for r in rows:
        lines.append(f"  {r['site']}, {r['series']}: n = {r['n']}, outside 90 %: "
                     f"{r['out90']:.3f} ({r['exp90']:.3f}), outside 99 %: {r['out99']:.3f} "
                     f"({r['exp99']:.3f}) - {r['text']}")
        if r["status"] == "warn":
            worst.append(f"{r['site']} ({r['series']})")
    n99 = sum(round(r["out99"] * r["n"]) for r in rows if r["series"] == "all")
    nums = {"outside_99": int(n99), "misfit_groups": worst}
    if worst:
        lines.append(
            "WARNING the model misses part of the data: " + ", ".join(worst) + ". Look at "
            "fit_residuals.png; a time range off in one series points at the drying law "
            "(another surface law, or the clock spread), a strength regime off at the "
            "strength law (--law front), isolated points at outliers or recording errors "
            "(listed below when the outlier component took them).")
    return lines, nums


OBS_SITES = ("Ic_obs", "Ic_var_obs", "samples_obs")
PREDICTIVE_BATCH = 200
"""Posterior draws per chunk of the pointwise log-likelihood and predictive pass."""


def _loglik_and_predictive(data, priors, kw, flat, key):
    """Pointwise log-likelihood and posterior-predictive draws of the observed sites (jit).

    One traced model run per draw gives both: each observed site's distribution scores the
    data (log-likelihood) and draws a replicate (predictive), so the forward model runs
    once per draw instead of once for ``log_likelihood`` and again for ``Predictive``.
    ``samples_obs`` gives one log-likelihood per sample (its I_c and σ together, eq. L3);
    its draws are split into ``Ic_sample_obs`` and ``sigma_obs``, and each sample's
    probability of being an outlier (eq. L4), averaged over the draws, is returned as
    ``outlier_prob``.
    """
    import jax
    import jax.numpy as jnp
    from numpyro import handlers

    from ._model import calibration_model

    def one(sample, k):
        k_model, k_pred = jax.random.split(k)
        model = handlers.substitute(handlers.seed(calibration_model, k_model), sample)
        tr = handlers.trace(model).get_trace(data, priors, **kw)
        names = [n for n in OBS_SITES if n in tr and tr[n]["is_observed"]]
        keys = jax.random.split(k_pred, len(names))
        ll = {n: tr[n]["fn"].log_prob(tr[n]["value"]) for n in names}
        pp = {n: tr[n]["fn"].sample(kk) for n, kk in zip(names, keys, strict=True)}
        rec = pp.pop("samples_obs", None)
        out = jnp.zeros(data.st_sigma.size)
        if rec is not None:
            pp["sigma_obs"] = rec[..., 1]
            if data.st_ic_rows.size:
                pp["Ic_sample_obs"] = rec[..., 0]
            site = tr["samples_obs"]
            if kw.get("outliers", True):
                out = site["fn"].outlier_prob(site["value"])
        return ll, pp, out

    @jax.jit
    def both(samples, key):
        n = jax.tree.leaves(samples)[0].shape[0]
        # in chunks of draws: vmapped over all of them at once, the clock-node intermediates
        # took 1.9 GB for the main job's 4 000 draws (docs/performance.md)
        ll, pp, out = jax.lax.map(lambda a: one(*a), (samples, jax.random.split(key, n)),
                                  batch_size=min(n, PREDICTIVE_BATCH))
        return ll, pp, out.mean(axis=0)

    return both(flat, key)


def write_outputs(cal: Calibration, out_dir, *, figures: bool = True, plan=None,
                  save_predictive: bool = False) -> Path:
    """Write posterior.nc, summary.csv, diagnostics.txt, run.json and figures atomically.

    ``out_dir`` follows the output policy (:mod:`cembond_jax._outputs`): it may be new, an
    empty folder or an earlier, unchanged output of ``cembond calibrate``; ``plan`` is the
    :class:`~cembond_jax._outputs.OutputPlan` that checked it (made here when None).
    posterior.nc holds the log-likelihood and posterior-predictive groups only with
    ``save_predictive`` (nearly all of the file when written: docs/calibration.md §6).
    """
    from .._io import strict_json
    from .._outputs import OutputPlan
    from ..report import provenance, write_report_or_warn
    from ._arviz import to_netcdf

    own = plan is None
    if own:
        plan = OutputPlan("calibrate")
        out_dir = plan.folder(out_dir)
    out_dir = Path(out_dir)
    with contextlib.ExitStack() as stack:
        if own:
            stack.callback(plan.release)
        tmp = stack.enter_context(plan.write_folder(out_dir))
        to_netcdf(cal.idata, tmp / "posterior.nc", predictive=save_predictive)
        cal.summary.to_csv(tmp / "summary.csv", float_format="%.6g")
        (tmp / "diagnostics.txt").write_text(cal.diagnostics)
        (tmp / "run.json").write_text(strict_json(
            {**cal.attrs, "diagnostics": cal.numbers, "provenance": provenance()},
            indent=2) + "\n")
        if figures:
            from ._plots import calibration_figures

            calibration_figures(cal, tmp)
        write_report_or_warn(tmp)  # report.html, from the files just written (issue 15)
    return out_dir
