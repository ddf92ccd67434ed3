"""The only module that talks to ArviZ (pinned ``>=0.22,<1``: the 0.x InferenceData API).

ArviZ 0.23 warns on import (FutureWarning about 1.0): filtered here. ``az.hdi`` on a bare
NumPy array ignores ``hdi_prob`` in 0.x, so HDIs are computed on InferenceData (through
``az.summary``) or by :func:`hdi` below.
"""

from __future__ import annotations

import json
import logging
import warnings

import numpy as np

SUMMARY_COLUMNS = ("mean", "sd", "hdi_5%", "hdi_95%", "r_hat", "ess_bulk", "ess_tail")
PARAM_ORDER = ("i_T", "D0_mm2_per_h", "t_T0_h", "h0_mm_per_h", "gamma", "water_exp",
               "size_exp", "sd_log_D", "sd_log_tT", "sd_log_h", "z_D", "z_tT", "z_h",
               "D_mm2_per_h", "t_T_h", "h_mm_per_h", "i_max", "m", "k",
               "sigma_L_kPa", "sigma_Ic", "sigma_log", "clock_sd", "outlier_frac", "I_c_true")

DIMS = {
    "D_mm2_per_h": ["series"],
    "t_T_h": ["series"],
    "h_mm_per_h": ["series"],
    "sigma_Ic": ["series"],
    "z_D": ["series"],
    "z_tT": ["series"],
    "D0_mm2_per_h": ["material"],
    "t_T0_h": ["material"],
    "h0_mm_per_h": ["material"],
    "z_h": ["series"],
    "I_c_true": ["latent_obs"],
    "Ic_obs": ["ic_obs"],
    "Ic_var_obs": ["ic_var_obs"],
    "samples_obs": ["strength_obs"],
    "Ic_sample_obs": ["strength_obs"],
    "sigma_obs": ["strength_obs"],
}
"""Dims of every site and observed variable. ``samples_obs`` (the joint density of a
sample's I_c and σ, eq. L3) is one log-likelihood per sample; its observed values and
predictive draws are kept as ``Ic_sample_obs`` (NaN where a sample's I_c is not observed)
and ``sigma_obs``."""


def az():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz

    # ArviZ logs shape complaints (one chain: no R-hat) straight to stderr; what matters of
    # them is in diagnostics.txt, and the CLI prints only one-line error/warning messages.
    # (ArviZ 0.x keeps its logger as ``arviz._log``, outside logging's registry.)
    for log in (logging.getLogger("arviz"), getattr(arviz, "_log", None)):
        if isinstance(log, logging.Logger):
            log.setLevel(logging.ERROR)
    return arviz


def hdi(x: np.ndarray, prob: float, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Highest-density interval of samples along ``axis`` (shortest interval, unimodal)."""
    x = np.sort(np.moveaxis(np.asarray(x), axis, 0), axis=0)
    n = x.shape[0]
    m = max(1, int(np.floor(prob * n)))
    widths = x[m:] - x[: n - m]
    i = np.argmin(widths, axis=0)
    lo = np.take_along_axis(x, i[None], 0)[0]
    hi = np.take_along_axis(x, (i + m)[None], 0)[0]
    return lo, hi


def tree_depth(num_steps) -> np.ndarray:
    """NUTS tree depth of each transition from its leapfrog steps, as numpyro and ArviZ
    count it: a tree that finished its d-th doubling has ``2^d − 1`` steps, one stopped
    inside it (a U-turn or a divergence) fewer, at least ``2^(d−1)``; so
    ``floor(log2 n) + 1`` (Stan's ``treedepth__`` is one less for the latter)."""
    n = np.maximum(np.asarray(num_steps), 1)
    return (np.floor(np.log2(n)) + 1).astype(np.int64)


def depth_saturated(num_steps, max_tree_depth: int) -> int:
    """Transitions whose trajectory the depth limit cut short (Stan's count, whose tree
    depth counts completed doublings only): all ``max_tree_depth`` doublings completed,
    ``2^max − 1`` leapfrog steps. A tree that stopped by itself inside its last doubling
    (fewer steps, the same :func:`tree_depth`) was not cut short."""
    return int((np.asarray(num_steps) >= 2 ** int(max_tree_depth) - 1).sum())


def coords_of(data) -> dict:
    mats = {} if data.conditions is None else {"material": list(data.conditions.materials)}
    return {
        **mats,
        "series": list(data.series),
        "ic_obs": np.arange(data.ic_obs.size),
        "strength_obs": np.arange(data.st_sigma.size),
        "ic_var_obs": np.asarray(data.var_rows),
        "latent_obs": np.asarray(data.latent_rows),
    }


def build_idata(result, *, log_lik: dict, post_pred: dict, attrs: dict):
    """InferenceData with posterior, sample_stats, log_likelihood, posterior_predictive,
    observed_data and constant_data (dims and coords named)."""
    arviz = az()
    data = result.data
    coords = coords_of(data)
    posterior = {k: v for k, v in result.samples.items() if k in PARAM_ORDER}
    stats = {
        "diverging": result.extra["diverging"].astype(bool),
        "n_steps": result.extra["num_steps"].astype(np.int64),
        "tree_depth": tree_depth(result.extra["num_steps"]),
        "acceptance_rate": result.extra["accept_prob"],
        "energy": result.extra["energy"],
        "lp": -result.extra["potential_energy"],
    }
    if result.modes is not None:  # eqs. W1-W2: mode of each chain, weight of each draw
        C, Dn = result.extra["diverging"].shape
        stats["mode"] = np.repeat(result.modes.labels[:, None], Dn, axis=1).astype(np.int64)
        stats["mode_weight"] = np.repeat(result.modes.chain_weight[:, None] * C, Dn, axis=1)
    observed = {"Ic_obs": data.ic_obs, "Ic_var_obs": data.ic_row_sd[data.var_rows] ** 2,
                "sigma_obs": data.st_sigma}
    if data.st_ic_rows.size:
        ic_s = np.full(data.st_sigma.size, np.nan)
        ic_s[data.st_ic_rows] = data.st_ic_obs[data.st_ic_rows]
        observed["Ic_sample_obs"] = ic_s
    observed = {k: v for k, v in observed.items() if k == "sigma_obs" or np.size(v)}
    constant = {
        "ic_t_h": (data.ic_t, "ic_obs"),
        "ic_series": (np.asarray(data.series)[data.ic_series], "ic_obs"),
        "ic_se": (data.ic_se, "ic_obs"),
        "ic_n": (data.ic_n, "ic_obs"),
        "strength_t_h": (data.st_t, "strength_obs"),
        "strength_series": (np.asarray(data.series)[data.st_series], "strength_obs"),
        "strength_I_c": (data.st_ic_obs, "strength_obs"),
        "strength_n": (data.st_n, "strength_obs"),
    }
    dims = dict(DIMS)
    dims.update({k: ["material"] for k in ("i_T", "k")  # bonds per material (eq. H5)
                 if k in posterior and np.ndim(posterior[k]) == 3})
    dims.update({k: [d] for k, (_, d) in constant.items()})
    used = {d for k, v in dims.items() for d in v}
    coords = {k: v for k, v in coords.items() if k in used}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata = arviz.from_dict(
            posterior=posterior,
            sample_stats=stats,
            log_likelihood=log_lik,
            posterior_predictive=post_pred,
            observed_data=observed,
            constant_data={k: v for k, (v, _) in constant.items()},
            coords=coords,
            dims=dims,
            attrs=_clean_attrs(attrs),
            posterior_attrs=_clean_attrs(attrs),
        )
    return idata


def _clean_attrs(attrs: dict) -> dict:
    """netCDF attributes are strings and numbers only: JSON-encode the rest."""
    out = {}
    for k, v in attrs.items():
        if isinstance(v, bool):
            out[k] = int(v)
        elif isinstance(v, (int, float, str)):
            out[k] = v
        else:
            out[k] = json.dumps(v, default=str)
    return out


PREDICTIVE_GROUPS = ("log_likelihood", "posterior_predictive")


def add_predictive_ranks(idata) -> None:
    """Store, per observation, its rank among its posterior-predictive draws (the number of
    draws below it) as ``constant_data.rank_<site>`` (attr ``n_draws``): a few bytes per
    observation that keep the misfit checks (the report, docs/calibration.md §5) when the
    predictive draws themselves are not written."""
    import xarray as xr

    pp = getattr(idata, "posterior_predictive", None)
    od = getattr(idata, "observed_data", None)
    cd = getattr(idata, "constant_data", None)
    if pp is None or od is None or cd is None:
        return
    for site in pp.data_vars:
        if site not in od.data_vars:
            continue
        rank, n, dims = predictive_ranks(pp[site], od[site])
        cd[f"rank_{site}"] = xr.DataArray(rank, dims=dims, coords={d: od[site][d] for d in dims
                                                                   if d in od[site].coords},
                                          attrs={"n_draws": n})


OUTLIER_LIST_PROB = 0.5
"""A sample is listed as an outlier in diagnostics.txt when its posterior outlier
probability (eq. L4) exceeds this."""


def add_outlier_prob(idata, prob: np.ndarray) -> None:
    """Store each strength sample's posterior probability of being an outlier (eq. L4) as
    ``constant_data.outlier_prob``."""
    import xarray as xr

    cd = idata.constant_data
    cd["outlier_prob"] = xr.DataArray(np.asarray(prob, float), dims=["strength_obs"],
                                      coords={"strength_obs": cd["strength_obs"]})


def outlier_lines(idata, limit: int = 20) -> list[str]:
    """diagnostics.txt lines listing the samples the posterior treats as outliers."""
    cd = getattr(idata, "constant_data", None)
    if cd is None or "outlier_prob" not in cd.data_vars:
        return ["outliers: not computed (run without the pointwise pass or with "
                "outliers = false)"]
    p = np.asarray(cd["outlier_prob"].values, float)
    sig = np.asarray(idata.observed_data["sigma_obs"].values, float)
    order = [int(j) for j in np.argsort(-p) if p[j] > OUTLIER_LIST_PROB]
    head = (f"outliers (posterior probability > {OUTLIER_LIST_PROB:g} of the outlier "
            f"component, eq. L4): {len(order)} of {p.size} strength samples")
    lines = [head]
    ser = np.asarray(cd["strength_series"].values).astype(str)
    t = np.asarray(cd["strength_t_h"].values, float)
    Ic = np.asarray(cd["strength_I_c"].values, float)
    for j in order[:limit]:
        lines.append(f"  strength row {j + 1}: series {ser[j]}, t_h {t[j]:g}, I_c {Ic[j]:.4g}, "
                     f"sigma {sig[j]:.4g}: p = {p[j]:.2f}")
    if len(order) > limit:
        lines.append(f"  … and {len(order) - limit} more (constant_data.outlier_prob in "
                     "posterior.nc)")
    return lines


def predictive_ranks(pred, obs) -> tuple[np.ndarray, int, list]:
    """Each observation's rank among its predictive draws (the number of draws below it):
    ``pred`` a (chain, draw, …) DataArray, ``obs`` the observed DataArray. Returns (ranks,
    number of draws, the observation dims)."""
    dims = [d for d in pred.dims if d not in ("chain", "draw")]
    p = np.asarray(pred.stack(_s=("chain", "draw")).transpose("_s", *dims).values)
    o = np.asarray(obs.transpose(*dims).values)
    rank = np.where(np.isnan(o), -1, np.sum(p < o[None], axis=0))  # -1: not observed
    return rank.astype(np.int32), int(p.shape[0]), dims


def to_netcdf(idata, path, *, predictive: bool = True) -> None:
    """Write ``idata`` (zlib-compressed); ``predictive=False`` leaves out
    :data:`PREDICTIVE_GROUPS` (4 chains × 1000 draws × every observation each)."""
    groups = [g for g in idata.groups() if predictive or g not in PREDICTIVE_GROUPS]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata.to_netcdf(str(path), engine="h5netcdf", compress=True, groups=groups)


def from_netcdf(path):
    arviz = az()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        idata = arviz.from_netcdf(str(path), engine="h5netcdf")
    return idata


def draw_weights(idata) -> np.ndarray | None:
    """Weights of the flattened (chain, draw) draws when the chains found several modes
    (eq. W2, ``sample_stats.mode_weight``); ``None`` when all draws weigh the same."""
    st = getattr(idata, "sample_stats", None)
    if st is None or "mode_weight" not in st.data_vars:
        return None
    w = np.asarray(st["mode_weight"].transpose("chain", "draw").values, float).ravel()
    if w.size == 0 or np.allclose(w, w[0]):
        return None
    return w / w.sum()


def resample_index(idata, n: int | None = None, seed: int = 0) -> np.ndarray | None:
    """Indices into the flattened draws that follow :func:`draw_weights` (``None``: all)."""
    from ._modes import systematic_index

    w = draw_weights(idata)
    if w is None:
        return None
    return systematic_index(w, w.size if n is None else n, np.random.default_rng(seed))


def summary_frame(idata, prob: float = 0.9):
    """One row per parameter (name first), columns :data:`SUMMARY_COLUMNS` (90 % HDI).

    When the chains found several modes (eq. W2) mean, sd and HDI are those of the
    mode-weighted draws; R-hat and ESS stay those of the raw chains.
    """
    arviz = az()
    names = [n for n in PARAM_ORDER if n in idata.posterior.data_vars]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df = arviz.summary(idata, var_names=names, hdi_prob=prob, round_to="none", kind="all")
    lo, hi = f"hdi_{(1 - prob) / 2 * 100:g}%", f"hdi_{(1 + prob) / 2 * 100:g}%"
    df = df.rename(columns={lo: "hdi_5%", hi: "hdi_95%"})
    df = df[list(SUMMARY_COLUMNS)].copy()
    idx = resample_index(idata)
    if idx is not None:
        for name in names:
            v = idata.posterior[name]
            extra = [d for d in v.dims if d not in ("chain", "draw")]
            x = np.asarray(v.transpose("chain", "draw", *extra).values, float)
            x = x.reshape((-1,) + x.shape[2:])[idx].reshape(idx.size, -1)
            a, b = hdi(x, prob)
            labels = ([name] if not extra else
                      [f"{name}[{', '.join(str(c) for c in np.atleast_1d(k))}]"
                       for k in v.stack(_i=extra)["_i"].values])
            for j, lab in enumerate(labels):
                if lab in df.index:
                    df.loc[lab, ["mean", "sd", "hdi_5%", "hdi_95%"]] = (
                        x[:, j].mean(), x[:, j].std(ddof=1), a[j], b[j])
    df.index.name = "parameter"
    return df


def _mode_report(idata) -> dict:
    """Number of modes, their shares and the worst R-hat within one mode (eqs. W1-W2)."""
    arviz = az()
    st = idata.sample_stats
    if "mode" not in st.data_vars:
        return {"n_modes": 1, "mode_shares": [1.0], "chains_per_mode": [],
                "max_r_hat_within_modes": float("nan")}
    lab = np.asarray(st["mode"].values)[:, 0]
    w = np.asarray(st["mode_weight"].values)[:, 0]
    M = int(lab.max()) + 1
    shares = [float(w[lab == m].sum() / w.sum()) for m in range(M)]
    worst = float("nan")
    if M > 1:
        names = [n for n in PARAM_ORDER if n in idata.posterior.data_vars]
        vals = []
        for m in range(M):
            ch = np.flatnonzero(lab == m)
            if ch.size < 2:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = arviz.rhat(idata.posterior[names].isel(chain=ch))
            vals += [float(np.nanmax(r[n].values)) for n in names]
        worst = max(vals) if vals else float("nan")
    return {"n_modes": M, "mode_shares": shares,
            "chains_per_mode": [int(np.sum(lab == m)) for m in range(M)],
            "max_r_hat_within_modes": worst}


def diagnostics_text(idata, summary, *, wall_s: float, chain_method: str, cfg) -> tuple[str, dict]:
    """The diagnostics report and its numbers: divergences, max R-hat, min ESS, E-BFMI,
    tree-depth saturation, and what to do about each warning."""
    arviz = az()
    st = idata.sample_stats
    n_div = int(st["diverging"].values.sum())
    n_tot = int(st["diverging"].size)
    depth_sat = depth_saturated(st["n_steps"].values, cfg.max_tree_depth)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            bfmi = np.atleast_1d(arviz.bfmi(idata))
        except Exception:  # pragma: no cover - degenerate energy
            bfmi = np.array([np.nan])
    rhat = summary["r_hat"].to_numpy(float)
    ess_b = summary["ess_bulk"].to_numpy(float)
    ess_t = summary["ess_tail"].to_numpy(float)
    def worst(x, fn, argfn):
        if not np.any(np.isfinite(x)):
            return float("nan"), "n/a"
        return float(fn(x)), str(summary.index[int(argfn(x))])

    max_rhat, worst_rhat = worst(rhat, np.nanmax, np.nanargmax)
    min_essb, worst_essb = worst(ess_b, np.nanmin, np.nanargmin)
    nums = {
        "divergences": n_div,
        "transitions": n_tot,
        "max_r_hat": max_rhat,
        "worst_r_hat": worst_rhat,
        "min_ess_bulk": min_essb,
        "worst_ess_bulk": worst_essb,
        "min_ess_tail": worst(ess_t, np.nanmin, np.nanargmin)[0],
        "min_bfmi": float(np.nanmin(bfmi)),
        "tree_depth_saturated": depth_sat,
        "wall_s": float(wall_s),
    }
    modes = _mode_report(idata)
    nums.update(modes)
    synthetic = bool(idata.posterior.attrs.get("synthetic", False))
    lines = [
        "cembond calibrate: sampler diagnostics",
        *(["data: SYNTHETIC (generated by the model, not measurements)"] if synthetic else []),
        f"chains: {cfg.chains} ({chain_method}), warmup {cfg.warmup}, draws {cfg.draws}, "
        f"seed {cfg.seed}, solver {cfg.solver}, n_nodes {cfg.n_nodes}",
        f"wall time (compilation included): {wall_s:.1f} s",
        f"divergences: {n_div} of {n_tot} transitions",
        f"max R-hat: {nums['max_r_hat']:.4f} ({nums['worst_r_hat']})",
        f"min ESS bulk: {nums['min_ess_bulk']:.0f} ({nums['worst_ess_bulk']}); "
        f"min ESS tail: {nums['min_ess_tail']:.0f}",
        f"min E-BFMI: {nums['min_bfmi']:.3f}",
        f"tree depth saturated: {depth_sat} transitions (max_tree_depth {cfg.max_tree_depth})",
        f"modes among the chains: {modes['n_modes']}"
        + (f" (mass shares {', '.join(f'{x:.3f}' for x in modes['mode_shares'])}; chains per "
           f"mode {modes['chains_per_mode']}; max R-hat within a mode "
           f"{modes['max_r_hat_within_modes']:.4f})" if modes["n_modes"] > 1 else ""),
        "",
    ]
    warn = []
    if modes["n_modes"] > 1:
        warn.append(
            f"WARNING the chains settled in {modes['n_modes']} separate modes (docs/"
            "calibration.md §3, eqs. W1-W2): the data admit more than one explanation, "
            "typically slow surface drying + fast diffusion vs the reverse. NUTS does not "
            "cross between them, so the mean, sd and HDI in summary.csv and the prediction "
            "bands weigh each mode by its estimated mass (shares above), not by its number "
            "of chains; R-hat across modes is large by construction. Check the pair plot; "
            "more series sharing i_T and k, or strength data near the onset, separate the "
            "modes. Run more chains (--chains 8) to make sure no mode is missed."
        )
    if n_div:
        warn.append(
            f"WARNING {n_div} divergent transitions: the sampler met curvature it could not "
            "follow; the posterior may be biased. Raise target_accept (config [sampler] "
            "target_accept = 0.95), check for parameters pinned at a prior bound in the pair "
            "plot, or tighten the priors of unidentified parameters."
        )
    if cfg.chains < 2:
        warn.append("WARNING one chain: R-hat cannot be computed; run >= 4 chains before "
                    "trusting convergence.")
    if modes["n_modes"] == 1 and nums["max_r_hat"] > 1.01:
        warn.append(
            f"WARNING R-hat {nums['max_r_hat']:.3f} > 1.01 ({nums['worst_r_hat']}): the chains "
            "disagree. Run longer (--warmup/--draws), look at the trace plot for a chain stuck "
            "in another mode, and do not use the results until R-hat <= 1.01."
        )
    if modes["n_modes"] > 1 and not modes["max_r_hat_within_modes"] <= 1.01:
        warn.append(
            "WARNING R-hat within a mode is > 1.01 or cannot be computed (a mode holds one "
            "chain): run more chains (--chains 8) and longer (--warmup/--draws)."
        )
    if not (nums["min_ess_bulk"] >= 400 and nums["min_ess_tail"] >= 400):
        warn.append(
            "WARNING ESS < 400 for some parameter: Monte Carlo error of means and HDIs is "
            "large. Increase --draws (ESS grows linearly) or --chains."
        )
    if nums["min_bfmi"] < 0.3:  # NaN compares False
        warn.append(
            f"WARNING E-BFMI {nums['min_bfmi']:.2f} < 0.3: poor exploration of the energy "
            "distribution (heavy tails or a funnel, often a noise scale near 0). Consider "
            "dense_mass = true or a tighter noise-scale prior."
        )
    if depth_sat:
        warn.append(
            f"WARNING {depth_sat} transitions hit max_tree_depth: efficiency, not validity. "
            "Raise max_tree_depth or use dense_mass = true for correlated parameters."
        )
    lines += warn or ["OK: no warnings (R-hat <= 1.01, ESS >= 400, no divergences)."]
    return "\n".join(lines) + "\n", nums


# --------------------------------------------------------------------- model comparison
LOO_VAR, LOO_DIM = "unit_loglik", "obs_unit"
"""The one pointwise log-likelihood variable LOO sees (dim ``obs_unit``: the I_c table rows,
then the strength samples; docs/calibration.md, "Model comparison", eq. MC1)."""


def relative_eff(idata) -> float:
    """The relative efficiency ``az.loo`` would use for this run's raw chains (1 for one
    chain, else the mean ESS of every posterior variable over the number of draws), for a
    log-likelihood whose draws no longer carry the chains (resampled by mode weight)."""
    arviz = az()
    post = idata.posterior
    if post.sizes["chain"] == 1:
        return 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ess = arviz.ess(post, method="mean")
    vals = np.hstack([np.ravel(ess[v].values) for v in ess.data_vars])
    return float(vals.mean() / (post.sizes["chain"] * post.sizes["draw"]))


def psis_loo(loglik: np.ndarray, *, reff: float):
    """PSIS-LOO (``az.loo``, pointwise) of a ``(chain, draw, unit)`` log-likelihood."""
    arviz = az()
    ll = np.asarray(loglik, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = arviz.dict_to_dataset({LOO_VAR: ll}, dims={LOO_VAR: [LOO_DIM]},
                                   coords={LOO_DIM: np.arange(ll.shape[-1])})
        idata = arviz.InferenceData(log_likelihood=ds)
        return arviz.loo(idata, pointwise=True, var_name=LOO_VAR, reff=reff)


def kfold_elpd(loo, elpd_i: np.ndarray, lppd: float):
    """The ELPDData of ``loo`` with its pointwise values replaced by K-fold ones
    (``elpd_i``), so that ``az.compare`` weighs and differences them like LOO values;
    ``p_loo`` becomes ``lppd − elpd`` and the Pareto k̂ stay PSIS's (a diagnostic only)."""
    e = loo.copy()
    elpd_i = np.asarray(elpd_i, float)
    e["elpd_loo"] = float(elpd_i.sum())
    e["se"] = float(np.sqrt(elpd_i.size * np.var(elpd_i)))
    e["p_loo"] = float(lppd - elpd_i.sum())
    e["loo_i"] = loo["loo_i"].copy(data=elpd_i)
    e["warning"] = False
    return e


def compare_elpd(elpds: dict):
    """``az.compare`` (stacking weights) of precomputed ELPDData, by model name."""
    arviz = az()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return arviz.compare(elpds, ic="loo", method="stacking", scale="log")
