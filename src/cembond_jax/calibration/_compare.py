"""Which calibration do the data support: PSIS-LOO and grouped K-fold (``cembond compare``).

Runs are compared on one pointwise log-likelihood with one variable per **observation unit**
(docs/calibration.md, "Model comparison", eq. MC1): an I_c table row (its ``Ic_obs`` term
plus its ``Ic_var_obs`` term where the row's replicate sd is observed) or a strength sample
(its ``samples_obs`` term, its measured I_c and strength together). It is read from
posterior.nc's ``log_likelihood`` group when the run saved it (``--save-predictive``) and
otherwise recomputed from the posterior draws and the run's own inputs, read again through
the calibrate command's loaders after their recorded checksums are verified
(:func:`pointwise_loglik`). ArviZ is called only through :mod:`._arviz`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import warnings
from pathlib import Path

import numpy as np

from .._errors import UserError

KFOLD_MODES = ("auto", "never", "always")
K_BINS = ((0.5, "k_le_0.5"), (0.7, "k_0.5_0.7"), (1.0, "k_0.7_1"), (math.inf, "k_gt_1"))
"""Pareto k̂ bins (upper edges, column names): good, ok, bad, very bad (Vehtari et al.
2017/2024)."""
CSV_COLUMNS = ("name", "elpd", "se", "d_elpd", "d_se", "weight", "p_loo", "n_units",
               *(c for _, c in K_BINS), "good_k", "k_high", "method", "loglik", "run")
"""compare.csv's columns. ``good_k`` is ArviZ's threshold for S draws, min(1 − 1/log10 S,
0.7) (Vehtari et al. 2024); ``k_high`` the units whose PSIS k̂ exceeds it: their LOO
estimate is unreliable, and ``--kfold auto`` then refits."""
METHODS = {"loo": "psis-loo", "kfold": "kfold-series"}
_DATA_VARS = ("ic_t_h", "ic_series", "ic_n", "strength_t_h", "strength_series",
              "strength_I_c", "strength_n")
"""constant_data variables that are data (the others, predictive ranks and outlier
probabilities, depend on the model)."""


@dataclasses.dataclass(frozen=True)
class Pointwise:
    """A run's pointwise log-likelihood, one column per observation unit (eq. MC1).

    Attributes:
        values: ``(chain, draw, unit)`` log-likelihood of each unit.
        series: ``(unit,)`` series of each unit (the K-fold groups).
        kind: ``(unit,)`` ``"ic_row"`` or ``"sample"``.
        row: ``(unit,)`` row of the unit in the I_c table or the strength table.
        source: ``"saved"`` (posterior.nc's log_likelihood group) or ``"recomputed"``.
    """

    values: np.ndarray
    series: np.ndarray
    kind: np.ndarray
    row: np.ndarray
    source: str

    @property
    def n_units(self) -> int:
        return int(self.values.shape[-1])


@dataclasses.dataclass(frozen=True)
class RunFolder:
    """A calibrate output folder as compare reads it."""

    path: Path
    idata: object
    run: dict  # run.json


def read_run_folder(path) -> RunFolder:
    """A ``cembond calibrate`` output folder (:class:`UserError` when it is not one)."""
    from .._outputs import MARKER
    from ._arviz import from_netcdf

    p = Path(path)
    if not p.is_dir():
        raise UserError(f"{p}: no such folder (give calibrate output folders)")
    marker = p / MARKER
    try:
        owner = json.loads(marker.read_text()).get("command") if marker.is_file() else None
    except (OSError, ValueError, AttributeError):
        owner = None
    if owner != "calibrate" or not (p / "run.json").is_file():
        raise UserError(f"{p}: not an output folder of `cembond calibrate` "
                        "(no calibrate marker or run.json)")
    if not (p / "posterior.nc").is_file():
        raise UserError(f"{p}: the calibration's posterior.nc is missing")
    try:
        run = json.loads((p / "run.json").read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"{p / 'run.json'}: not readable JSON ({type(exc).__name__})") from None
    try:
        idata = from_netcdf(p / "posterior.nc")
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad file
        raise UserError(f"{p / 'posterior.nc'}: not a readable posterior "
                        f"({type(exc).__name__})") from None
    if "posterior" not in idata.groups() or "i_T" not in idata.posterior.data_vars:
        raise UserError(f"{p / 'posterior.nc'}: not a cembond calibration posterior")
    if "observed_data" not in idata.groups() or "constant_data" not in idata.groups():
        raise UserError(f"{p / 'posterior.nc'}: has no observed_data/constant_data group")
    return RunFolder(p, idata, run if isinstance(run, dict) else {})


# ------------------------------------------------------------------ the observation units


def unit_loglik(ll: dict, var_rows, n_ic: int, n_st: int) -> np.ndarray:
    """Eq. MC1: the per-site pointwise log-likelihoods (``(…, n_site)`` arrays by site name)
    summed into one value per unit ``(…, n_ic + n_st)``: each I_c row's ``Ic_obs`` term plus
    its ``Ic_var_obs`` term (rows ``var_rows``), then each sample's ``samples_obs`` term."""
    lead = np.shape(next(iter(ll.values())))[:-1] if ll else ()
    ic = np.array(ll["Ic_obs"], float) if "Ic_obs" in ll else np.zeros(lead + (n_ic,))
    if "Ic_var_obs" in ll and len(var_rows):
        ic[..., np.asarray(var_rows, int)] += np.asarray(ll["Ic_var_obs"], float)
    st = np.asarray(ll["samples_obs"], float) if "samples_obs" in ll else np.zeros(lead + (n_st,))
    if ic.shape[-1] != n_ic or st.shape[-1] != n_st:
        raise UserError("the log-likelihood does not match the observations")
    return np.concatenate([ic, st], axis=-1)


def _labels(idata) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cd = idata.constant_data
    ic_s = np.asarray(cd["ic_series"].values).astype(str) if "ic_series" in cd else np.zeros(0, str)
    st_s = np.asarray(cd["strength_series"].values).astype(str)
    series = np.concatenate([ic_s, st_s])
    kind = np.array(["ic_row"] * ic_s.size + ["sample"] * st_s.size)
    row = np.concatenate([np.arange(ic_s.size), np.arange(st_s.size)])
    return series, kind, row


def _n_obs(idata) -> tuple[int, int]:
    od = idata.observed_data
    n_ic = int(od["Ic_obs"].size) if "Ic_obs" in od.data_vars else 0
    return n_ic, int(od["sigma_obs"].size)


def _group_arrays(ds, names) -> dict:
    """The variables ``names`` of an InferenceData group as (chain, draw, …) arrays."""
    out = {}
    for name in names:
        if name in ds.data_vars:
            v = ds[name]
            extra = [d for d in v.dims if d not in ("chain", "draw")]
            out[name] = np.asarray(v.transpose("chain", "draw", *extra).values, float)
    return out


def _saved(idata) -> dict | None:
    """posterior.nc's log_likelihood group as (chain, draw, site) arrays, or None."""
    from ._calibrate import OBS_SITES

    if "log_likelihood" not in idata.groups():
        return None
    return _group_arrays(idata.log_likelihood, OBS_SITES) or None


def run_inputs(rf: RunFolder):
    """The run's inputs read again through the calibrate command's loaders, after checking
    that every input file still has the SHA-256 that run.json recorded: ``(ic, strength,
    metadata, config)``."""
    from .._errors import DataWarning
    from .._outputs import sha256_file
    from ._cli import INPUT_OPTIONS, load_inputs

    inputs, sums = rf.run.get("inputs"), rf.run.get("input_checksums")
    if not isinstance(inputs, dict) or not isinstance(sums, dict):
        raise UserError(f"{rf.path}: run.json does not record the calibration's inputs, so its "
                        "log-likelihood cannot be recomputed: calibrate again (with "
                        "--save-predictive to store it)")
    cwd = Path(inputs.get("cwd") or ".")
    for key, digest in sums.items():
        f = Path(key) if os.path.isabs(key) else cwd / key
        if not f.is_file():
            raise UserError(f"{rf.path}: input {f} of the calibration is missing: cannot "
                            "recompute its log-likelihood")
        if sha256_file(f) != digest:
            raise UserError(f"{rf.path}: input {f} changed since the calibration (its "
                            "SHA-256 differs from run.json): cannot recompute its "
                            "log-likelihood; calibrate again")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)  # the calibration reported them
        return load_inputs(*(inputs.get(k) for k in INPUT_OPTIONS))


def run_model(rf: RunFolder, inputs=None):
    """``(ModelData, priors, model kwargs, RunConfig)`` of a run: its data (``inputs``, the
    ``(ic, strength, metadata, config)`` of :func:`run_inputs`, read here when None) with
    its recorded settings."""
    from .._errors import DataWarning
    from ._calibrate import model_inputs
    from ._posterior import decode_attr
    from ._runner import RunConfig

    ic, strength, meta, cfg = run_inputs(rf) if inputs is None else inputs
    rc = rf.run.get("run_config", decode_attr(rf.idata.posterior.attrs.get("run_config", "{}")))
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    # a run from before clock_refine ran its curves on the clock nodes alone: 1, not auto;
    # one from before init_mass started NUTS from the unit mass matrix
    run = RunConfig(**{"clock_refine": 1, "init_mass": "identity",
                       **{k: v for k, v in dict(rc).items() if k in fields},
                       "progress_bar": False})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        data, priors, _, _ = model_inputs(ic, strength, metadata=meta, config=cfg,
                                          surface=run.surface, hierarchy=run.hierarchy,
                                          diffusion=run.diffusion)
    return data, priors, run.model_kwargs(), run


def _flat_posterior(idata) -> dict:
    """Every latent site of the posterior group as flat (chain·draw, …) arrays."""
    from ._arviz import PARAM_ORDER

    return {k: x.reshape((-1,) + x.shape[2:])
            for k, x in _group_arrays(idata.posterior, PARAM_ORDER).items()}


def _site_loglik(data, priors, kw, flat) -> dict:
    """The pointwise log-likelihood of the observed sites (``OBS_SITES``) of
    :func:`~._model.calibration_model` at the draws ``flat`` (``(n, …)`` arrays by latent
    site), through NumPyro's ``log_likelihood`` (one jitted, vectorised program)."""
    import jax
    import jax.numpy as jnp
    from numpyro.infer import log_likelihood

    from ._calibrate import OBS_SITES
    from ._model import calibration_model

    @jax.jit
    def ll(samples):
        out = log_likelihood(calibration_model, samples, data, priors, parallel=True, **kw)
        return {k: v for k, v in out.items() if k in OBS_SITES}

    res = ll({k: jnp.asarray(v) for k, v in flat.items()})
    return {k: np.asarray(v, float) for k, v in res.items()}


def pointwise_loglik(run_dir, *, recompute: bool = False) -> Pointwise:
    """The pointwise log-likelihood of a calibrate output folder, one value per observation
    unit and draw (eq. MC1).

    Taken from posterior.nc's ``log_likelihood`` group when the run saved it (``calibrate
    --save-predictive``), unless ``recompute``; otherwise recomputed from the posterior
    draws with the run's recorded model settings and its own input data, read again
    through the calibrate command's loaders (:func:`run_inputs`: a changed or missing input
    file is a :class:`UserError`), by NumPyro's ``log_likelihood`` on
    :func:`~._model.calibration_model`.

    Raises:
        UserError: the inputs cannot be read again, or some unit's log-likelihood is not
            finite in some draw.
    """
    rf = run_dir if isinstance(run_dir, RunFolder) else read_run_folder(run_dir)
    idata = rf.idata
    n_ic, n_st = _n_obs(idata)
    series, kind, row = _labels(idata)
    saved = None if recompute else _saved(idata)
    if saved is not None:
        vr = (idata.log_likelihood["Ic_var_obs"].coords["ic_var_obs"].values
              if "Ic_var_obs" in saved else [])
        pw = Pointwise(unit_loglik(saved, vr, n_ic, n_st), series, kind, row, "saved")
    else:
        data, priors, kw, _ = run_model(rf)
        _check_same_data(rf, data)
        ll = _site_loglik(data, priors, kw, _flat_posterior(idata))
        C, Dn = idata.posterior.sizes["chain"], idata.posterior.sizes["draw"]
        u = unit_loglik(ll, data.var_rows, n_ic, n_st)
        pw = Pointwise(u.reshape(C, Dn, -1), series, kind, row, "recomputed")
    _check_finite(rf, pw)
    return pw


def _check_finite(rf: RunFolder, pw: Pointwise) -> None:
    bad = ~np.isfinite(pw.values.reshape(-1, pw.n_units))
    if bad.any():
        u = int(np.flatnonzero(bad.any(axis=0))[0])
        what = "I_c table row" if pw.kind[u] == "ic_row" else "strength table row"
        raise UserError(f"{rf.path}: the log-likelihood of {what} {int(pw.row[u]) + 1} "
                        f"(series {pw.series[u]}) is not finite in {int(bad[:, u].sum())} of "
                        f"{bad.shape[0]} draws: PSIS-LOO cannot use it")


def _check_same_data(rf: RunFolder, data) -> None:
    """The data read again are those the posterior was fitted to (observed values)."""
    od = rf.idata.observed_data
    pairs = [("sigma_obs", data.st_sigma)]
    if "Ic_obs" in od.data_vars:
        pairs.append(("Ic_obs", data.ic_obs))
    for name, x in pairs:
        y = np.asarray(od[name].values, float)
        if y.shape != np.shape(x) or not np.array_equal(y, x):
            raise UserError(f"{rf.path}: its inputs read again do not give the data of its "
                            f"posterior ({name} differs): cannot recompute its log-likelihood")


# ------------------------------------------------------------------ same data?


def data_signature(idata) -> dict:
    """What the model observed, from posterior.nc alone: every observed_data variable, the
    data variables of constant_data (times, series, replicate counts, measured I_c) and the
    strength unit. Two runs are comparable only when these are equal."""
    sig = {"strength_unit": np.asarray(str(idata.posterior.attrs.get("strength_unit", "")))}
    for name in sorted(idata.observed_data.data_vars):
        sig[f"observed_data.{name}"] = np.asarray(idata.observed_data[name].values)
    cd = idata.constant_data
    for name in _DATA_VARS:
        if name in cd.data_vars:
            sig[f"constant_data.{name}"] = np.asarray(cd[name].values)
    return sig


def _equal(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind in "fc" and b.dtype.kind in "fc":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a.astype(str), b.astype(str)))


def check_same_data(runs: list[RunFolder]) -> None:
    """:class:`UserError` unless every run was calibrated on the first run's data."""
    ref = data_signature(runs[0].idata)
    for rf in runs[1:]:
        sig = data_signature(rf.idata)
        diff = sorted(set(ref) ^ set(sig)) or [k for k in ref if not _equal(ref[k], sig[k])]
        if diff:
            raise UserError(f"{rf.path} was calibrated on other data than {runs[0].path} "
                            f"({_where(diff[0], ref, sig)}): compare only runs on the same "
                            "data")


def _where(key: str, ref: dict, sig: dict) -> str:
    """Which entry of ``key`` differs first, with both values."""
    if key not in ref or key not in sig:
        return f"{key} is in one run only"
    a, b = np.asarray(ref[key]), np.asarray(sig[key])
    if a.shape != b.shape:
        return f"{key} differs: {a.size} values against {b.size}"
    if a.ndim == 0:
        return f"{key} differs: {a.item()!r} against {b.item()!r}"
    ne = [not _equal(x, y) for x, y in zip(a.ravel(), b.ravel(), strict=True)]
    i = ne.index(True)
    return (f"{key} differs at row {i + 1}: {a.ravel()[i].item()!r} against "
            f"{b.ravel()[i].item()!r}")


# ------------------------------------------------------------------ grouped K-fold


def _rows(table, mask):
    """The rows ``mask`` of an I_c or strength table."""
    n = len(table)
    return dataclasses.replace(table, **{
        f.name: np.asarray(getattr(table, f.name))[mask]
        for f in dataclasses.fields(table)
        if isinstance(getattr(table, f.name), np.ndarray) and len(getattr(table, f.name)) == n})


def _logmeanexp(x: np.ndarray, log_w: np.ndarray | None = None, axis: int = 0) -> np.ndarray:
    from scipy.special import logsumexp

    if log_w is None:
        return logsumexp(x, axis=axis) - math.log(x.shape[axis])
    return logsumexp(x + log_w[:, None], axis=axis)


def _refit_config(cfg: dict, ic) -> dict:
    """The run's config with ``[model] sample_ic = "auto"`` resolved as for the whole data
    (``prepare_data``: only the latent rows' measured I_c with an I_c table, all without),
    so that a refit on fewer series observes the same kind of measurements even where the
    left-out series held every I_c table row."""
    model = dict(cfg.get("model", {}))
    if model.get("sample_ic", "auto") == "auto":
        model["sample_ic"] = "none" if len(ic) else "all"
    return {**cfg, "model": model}


def _heldout_draws(names, data, priors, fit, n_latent: int, rng) -> dict:
    """Draws of every latent site of the whole-data model from a refit ``fit`` (a
    :class:`~._calibrate.Calibration` on fewer series): the shared parameters and the fitted
    series' own from the refit, the left-out series' own (``D``, ``t_T``, ``sigma_Ic``)
    from their priors, and each sample's latent true index ``I_c_true`` from its prior
    U(0, 1) (only the left-out units are scored)."""
    from ._priors import PER_SERIES, numpy_draws

    samp = {k: np.asarray(v) for k, v in fit.result.samples.items()}
    n = samp["i_T"].shape[0] * samp["i_T"].shape[1]
    kept = list(fit.data.series)
    out = {}
    for name in names:
        if name in PER_SERIES:
            x = numpy_draws(priors[name], (n, len(data.series)), rng)
            if name in samp:
                got = samp[name].reshape(n, -1)
                for j, t in enumerate(data.series):
                    if t in kept:
                        x[:, j] = got[:, kept.index(t)]
        elif name == "I_c_true":
            x = rng.uniform(size=(n, n_latent))
        elif name in samp and samp[name].ndim == 3 and data.conditions is not None:
            # per material (n, M): by name, since a refit without a material's only series
            # has fewer materials; a material the refit lacks takes its prior
            mats, got = list(data.conditions.materials), samp[name].reshape(n, -1)
            fit_mats = list(fit.data.conditions.materials)
            x = numpy_draws(priors[name], (n, len(mats)), rng)
            for m, mat in enumerate(mats):
                if mat in fit_mats:
                    x[:, m] = got[:, fit_mats.index(mat)]
        elif name in samp:  # shared (n,)
            x = samp[name].reshape((n,) + samp[name].shape[2:])
        else:  # a shared site the refit's model does not have: its prior
            x = numpy_draws(priors[name], (n,), rng)
        out[name] = x
    return out


def kfold_pointwise(run_dir, *, seed: int = 0, log=None) -> np.ndarray:
    """Grouped K-fold by series: the elpd of every observation unit (eq. MC3), each from the
    posterior of a refit without its series.

    Each series in turn is left out: the run is calibrated again by
    :func:`~._calibrate.calibrate` on the other series' rows of its own inputs, with its
    recorded config and :class:`~._runner.RunConfig` (law, solver, grid, chains, warmup,
    draws, seed), and the left-out series' units are scored with that posterior's draws
    (weighted by their mode weights, eq. W2). The left-out series' own parameters (``D``,
    ``t_T`` and, where inferred, ``sigma_Ic``) come from their priors, so this scores the
    prediction of a **new series**. Costs one calibration per series; ``log(message)``
    reports progress.

    Raises:
        UserError: fewer than 2 series, a series holding all the strength data, or inputs
            that cannot be read again (:func:`run_inputs`).
    """
    from ._arviz import PARAM_ORDER, draw_weights
    from ._calibrate import calibrate

    rf = run_dir if isinstance(run_dir, RunFolder) else read_run_folder(run_dir)
    ic, st, meta, cfg = inputs = run_inputs(rf)
    data, priors, kw, run = run_model(rf, inputs)
    _check_same_data(rf, data)
    if len(data.series) < 2:
        raise UserError(f"{rf.path}: K-fold by series needs at least 2 series "
                        f"(this run has {len(data.series)})")
    cfg = _refit_config(cfg, ic)
    names = [n for n in PARAM_ORDER if n in rf.idata.posterior.data_vars]
    if data.conditions is not None:  # the hierarchy's D, t_T, h are deterministic: the map
        # and the left-out series' new effect (drawn from its prior, eq. H4) give them
        names = [n for n in names if n not in ("D_mm2_per_h", "t_T_h", "h_mm_per_h")]
    series, _, _ = _labels(rf.idata)
    rng = np.random.default_rng(seed)
    ic_ser, st_ser = np.asarray(ic.series).astype(str), np.asarray(st.series).astype(str)
    folds = []  # (units left out, draws, weights of the draws or None)
    for i, s in enumerate(data.series):
        if not np.any(st_ser != s):
            raise UserError(f"{rf.path}: series {s} holds all the strength data: it cannot be "
                            "left out")
        if log is not None:
            log(f"{rf.path.name}: refit without series {s} ({i + 1}/{len(data.series)})")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = calibrate(_rows(ic, ic_ser != s), _rows(st, st_ser != s), metadata=meta,
                            config=cfg, run=run, predictive=False)
        folds.append((series == s,
                      _heldout_draws(names, data, priors, fit, data.latent_rows.size, rng),
                      draw_weights(fit.idata)))
    # one program scores every fold's draws
    flat = {k: np.concatenate([f[1][k] for f in folds]) for k in names}
    ll = unit_loglik(_site_loglik(data, priors, kw, flat), data.var_rows,
                     data.ic_obs.size, data.st_sigma.size)
    out, start = np.full(series.size, np.nan), 0
    for held, draws, w in folds:
        part = ll[start:start + draws["i_T"].shape[0]]
        start += part.shape[0]
        out[held] = _logmeanexp(part[:, held], None if w is None else np.log(w))
    return out


# ------------------------------------------------------------------ the comparison


@dataclasses.dataclass
class Comparison:
    """The result of :func:`compare_runs`.

    Attributes:
        table: one row per model, best first (:data:`CSV_COLUMNS`).
        pointwise: each model's :class:`Pointwise`.
        elpd: each model's ArviZ ELPDData (the K-fold values where K-fold was used).
        method: ``"psis-loo"`` or ``"kfold-series"``; note: why K-fold was (not) used.
        synthetic: whether any run was calibrated on synthetic data.
    """

    table: object
    pointwise: dict
    elpd: dict
    method: str
    note: str
    synthetic: bool


def k_counts(pareto_k) -> dict:
    """The number of units per Pareto k̂ bin (:data:`K_BINS`)."""
    k = np.asarray(pareto_k, float)
    out, lo = {}, -math.inf
    for hi, col in K_BINS:
        out[col] = int(np.sum((k > lo) & (k <= hi))) if math.isfinite(hi) else int(np.sum(k > lo))
        lo = hi
    return out


def k_high(loo) -> int:
    """The units whose Pareto k̂ exceeds ArviZ's threshold for the number of draws
    (``good_k`` = min(1 − 1/log10 S, 0.7)): their PSIS-LOO estimate is unreliable."""
    return int(np.sum(np.asarray(loo.pareto_k, float) > float(loo["good_k"])))


def _choose(kfold: str, high: dict, loos: dict, n_series: int) -> tuple[bool, str]:
    """Whether K-fold replaces PSIS-LOO, and the note that says why (or why not)."""
    flagged = {n: c for n, c in high.items() if c}
    why = ("; ".join(f"{n}: {c} of {loos[n]['n_data_points']} units with Pareto k > "
                     f"{float(loos[n]['good_k']):.2f}" for n, c in flagged.items()))
    if kfold == "always":
        return True, "grouped K-fold by series (--kfold always)"
    if not flagged:
        return False, "PSIS-LOO (every Pareto k below its threshold)"
    if kfold == "never":
        return False, f"PSIS-LOO, unreliable for some units ({why}; --kfold never)"
    if n_series < 2:
        return False, (f"PSIS-LOO, unreliable for some units ({why}); K-fold by series "
                       "needs at least 2 series")
    return True, f"grouped K-fold by series (PSIS-LOO unreliable: {why})"


def _loo_input(pw: Pointwise, idata, seed: int) -> np.ndarray:
    """The (chain, draw, unit) log-likelihood LOO sees: draws resampled by their mode
    weights (eq. W2) into one chain when the run found several modes."""
    from ._arviz import resample_index

    idx = resample_index(idata, seed=seed)
    if idx is None:
        return pw.values
    return pw.values.reshape(-1, pw.n_units)[idx][None]


def _names(runs, names) -> list[str]:
    if names is None:
        names = [rf.path.name for rf in runs]
        if len(set(names)) < len(names):
            names = [str(rf.path) for rf in runs]
    if len(names) != len(runs):
        raise UserError(f"--names: give one name per run ({len(runs)}), got {len(names)}")
    if len(set(names)) < len(names):
        raise UserError("--names: the names must differ")
    if not all(str(n).strip() for n in names):
        raise UserError("--names: a name is empty")
    return list(names)


def compare_runs(run_dirs, *, names=None, kfold: str = "auto", seed: int = 0,
                 log=None) -> Comparison:
    """Compare calibrations of the same data by their expected log predictive density.

    PSIS-LOO (``az.loo``) on the pointwise log-likelihood of eq. MC1 (draws resampled by
    mode weight first), Pareto k̂ counts, and ``az.compare`` (elpd, se, Δelpd, se(Δ),
    stacking weights). ``kfold``: ``"auto"`` replaces LOO by grouped K-fold by series
    (:func:`kfold_pointwise`, one calibration per series and run) for **every** model when
    some unit of some model has k̂ above ArviZ's threshold ``good_k`` (the two estimate
    different things, so they are not mixed); ``"always"``, ``"never"``. ``seed``: the
    mode-weight resampling and the K-fold prior draws; ``log(message)``: K-fold progress.

    Raises:
        UserError: fewer than 2 runs, a folder that is not a calibrate output, runs on
            different data, a run whose log-likelihood cannot be had.
    """
    import pandas as pd

    from ._arviz import compare_elpd, kfold_elpd, psis_loo, relative_eff

    if kfold not in KFOLD_MODES:
        raise UserError(f"--kfold must be one of {', '.join(KFOLD_MODES)}, got {kfold!r}")
    run_dirs = list(run_dirs)
    if len(run_dirs) < 2:
        raise UserError(f"compare needs at least 2 runs, got {len(run_dirs)}")
    paths = [Path(os.path.abspath(p)).resolve() for p in run_dirs]
    if len(set(paths)) < len(paths):
        raise UserError("the same run is given twice")
    runs = [read_run_folder(p) for p in run_dirs]
    names = _names(runs, names)
    check_same_data(runs)
    pws = {n: pointwise_loglik(rf) for n, rf in zip(names, runs, strict=True)}
    loos = {n: psis_loo(_loo_input(pws[n], rf.idata, seed), reff=relative_eff(rf.idata))
            for n, rf in zip(names, runs, strict=True)}
    high = {n: k_high(e) for n, e in loos.items()}
    n_series = min(len(set(pw.series.tolist())) for pw in pws.values())
    use_kfold, note = _choose(kfold, high, loos, n_series)
    elpds = dict(loos)
    if use_kfold:
        for n, rf in zip(names, runs, strict=True):
            elpd_i = kfold_pointwise(rf, seed=seed, log=log)
            lppd = float(_logmeanexp(_loo_input(pws[n], rf.idata, seed)[0]).sum())
            elpds[n] = kfold_elpd(loos[n], elpd_i, lppd)
    method = METHODS["kfold" if use_kfold else "loo"]
    cmp = compare_elpd(elpds)
    rows = []
    for n in cmp.index:
        r = cmp.loc[n]
        rows.append({"name": n, "elpd": float(r["elpd_loo"]), "se": float(r["se"]),
                     "d_elpd": float(r["elpd_diff"]), "d_se": float(r["dse"]),
                     "weight": float(r["weight"]), "p_loo": float(r["p_loo"]),
                     "n_units": pws[n].n_units, **k_counts(loos[n].pareto_k),
                     "good_k": float(loos[n]["good_k"]), "k_high": high[n],
                     "method": method, "loglik": pws[n].source,
                     "run": str(runs[names.index(n)].path)})
    table = pd.DataFrame(rows, columns=list(CSV_COLUMNS))
    synthetic = any(bool(rf.run.get("synthetic", False)) for rf in runs)
    return Comparison(table, pws, elpds, method, note, synthetic)


def comparison_lines(cmp: Comparison) -> list[str]:
    """One terminal line per model, best first."""
    out = []
    for r in cmp.table.to_dict("records"):
        out.append(f"{r['name']}: elpd {r['elpd']:.1f} (se {r['se']:.1f}), d_elpd "
                   f"{r['d_elpd']:.1f} (se {r['d_se']:.1f}), weight {r['weight']:.3f}, p_loo "
                   f"{r['p_loo']:.1f}, {r['method']}; PSIS Pareto k > {r['good_k']:.2f}: "
                   f"{r['k_high']} of {r['n_units']} units")
    return out


def comparison_figure(cmp: Comparison, path) -> None:
    """compare.png: each model's elpd ± se and its Δelpd ± se(Δ) from the best."""
    from ._plots import _plt, label_synthetic

    plt = _plt()
    t = cmp.table
    y = np.arange(len(t))[::-1]
    fig, ax = plt.subplots(figsize=(6.4, 1.2 + 0.5 * len(t)))
    ax.errorbar(t["elpd"], y, xerr=t["se"], fmt="o", color="C0", label="elpd ± se")
    best = float(t["elpd"].iloc[0])
    ax.errorbar(t["elpd"].iloc[1:], y[1:] - 0.2, xerr=t["d_se"].iloc[1:], fmt="^",
                color="C1", mfc="none", label="best − Δelpd ± se(Δ)")
    ax.axvline(best, color="0.6", lw=0.8, ls="--")
    ax.set_yticks(y, [f"{n} (w = {w:.3f})" for n, w in zip(t["name"], t["weight"],
                                                            strict=True)])
    ax.set_xlabel(f"expected log predictive density ({cmp.method})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.suptitle("Model comparison")
    fig.set_layout_engine("tight")  # laid out once, as it is saved
    label_synthetic(fig, cmp.synthetic)
    fig.savefig(path, dpi=120, format="png", bbox_inches="tight")
    plt.close(fig)


def write_comparison(cmp: Comparison, out, *, figure: bool = True, plan=None) -> list[Path]:
    """Write the CSV (and the figure, ``out`` with suffix .png) through the output policy."""
    from .._outputs import OutputPlan

    own = plan is None
    if own:
        plan = OutputPlan("compare")
        out = plan.file(out, "--out")
        if figure:
            plan.file(Path(out).with_suffix(".png"), "--out (figure)", suffixes=(".png",))
    out = Path(out)
    contents = {out: cmp.table.to_csv(index=False, float_format="%.6g")}
    if figure:
        contents[out.with_suffix(".png")] = lambda p: comparison_figure(cmp, p)
    try:
        return plan.write_files(contents)
    finally:
        if own:
            plan.release()
