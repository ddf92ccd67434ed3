"""Figures of a calibration (traces, pair plot, fits with bands) and of predictions.

Matplotlib is imported lazily with the Agg backend; plain matplotlib (not ArviZ plotting)
keeps the figures fast and predictable.
"""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _scalars(idata, max_rows: int = 16):
    """(label, array (chains, draws)) of every scalar parameter (latent I_c excluded)."""
    from ._arviz import PARAM_ORDER

    post = idata.posterior
    out = []
    for name in PARAM_ORDER:
        if name not in post.data_vars or name == "I_c_true":
            continue
        v = post[name]
        extra = [d for d in v.dims if d not in ("chain", "draw")]  # series or material
        if extra:
            for s in v.coords[extra[0]].values:
                out.append((f"{name}[{s}]", v.sel({extra[0]: s}).values))
        else:
            out.append((name, v.values))
    return out[:max_rows]


def trace_figure(idata):
    plt = _plt()
    rows = _scalars(idata)
    fig, ax = plt.subplots(len(rows), 2, figsize=(10, 1.6 * len(rows)), squeeze=False,
                           gridspec_kw={"width_ratios": [3, 1]})
    for i, (label, x) in enumerate(rows):
        for c in range(x.shape[0]):
            ax[i, 0].plot(x[c], lw=0.4, alpha=0.8)
            ax[i, 1].hist(x[c], bins=40, histtype="step", density=True)
        ax[i, 0].set_ylabel(label, fontsize=7)
        ax[i, 1].set_yticks([])
    ax[-1, 0].set_xlabel("draw")
    fig.suptitle("traces (one colour per chain)")
    fig.set_layout_engine("tight")
    return fig


def pair_figure(idata, max_params: int = 7, n: int = 1000):
    plt = _plt()
    rows = _scalars(idata)[:max_params]
    div = idata.sample_stats["diverging"].values.ravel()
    flat = [x.ravel() for _, x in rows]
    m = flat[0].size
    idx = np.random.default_rng(0).choice(m, min(n, m), replace=False)
    k = len(rows)
    fig, ax = plt.subplots(k, k, figsize=(1.7 * k, 1.7 * k), squeeze=False)
    for i in range(k):
        for j in range(k):
            a = ax[i, j]
            if j > i:
                a.axis("off")
                continue
            if i == j:
                a.hist(flat[i], bins=40, color="0.4")
            else:
                a.scatter(flat[j][idx], flat[i][idx], s=1, alpha=0.3, color="C0")
                d = np.flatnonzero(div)
                if d.size:
                    a.scatter(flat[j][d], flat[i][d], s=4, color="red")
            a.tick_params(labelsize=5)
            if i == k - 1:
                a.set_xlabel(rows[j][0], fontsize=6)
            if j == 0 and i > 0:
                a.set_ylabel(rows[i][0], fontsize=6)
    fig.suptitle("pair plot (red: divergent transitions)")
    fig.set_layout_engine("tight")
    return fig


def _grid_axes(plt, n, w=3.6, h=2.8):
    cols = min(3, n)
    rows = -(-n // cols)
    fig, ax = plt.subplots(rows, cols, figsize=(w * cols, h * rows), squeeze=False)
    for a in ax.ravel()[n:]:
        a.axis("off")
    return fig, ax.ravel()


def subsample(post, n_draws: int, seed: int = 0):
    """``n_draws`` of the posterior draws, drawn without replacement (all when fewer)."""
    sel = np.random.default_rng(seed).choice(post.n, min(n_draws, post.n), replace=False)
    return post.take(sel)


def _data_t_max(data) -> float:
    """The latest drying time of the data (at least 1 h): the figures' time axes end past it."""
    return max(float(np.nanmax(np.concatenate([data.ic_t, data.st_t[data.st_has_t],
                                                [1.0]]))), 1.0)


def _sample_ic_rows(data, s: int) -> np.ndarray:
    """Mask of the strength samples of series ``s`` whose measured I_c is observed and whose
    drying time is known (what the I_c(t) panels plot as samples)."""
    rec = np.zeros(data.st_sigma.size, bool)
    rec[data.st_ic_rows] = True
    return rec & (data.st_series == s) & data.st_has_t


def fit_figures(cal, n_draws: int = 400):
    """I_c(t) and σ(I_c) of every series: posterior median, 50/90 % bands, the data."""
    from ._predict import curves, draws_from_idata, quantiles, sigma_vs_ic_band

    plt = _plt()
    post = draws_from_idata(cal.idata)
    sub = subsample(post, n_draws)
    data = cal.data
    t = np.linspace(0.0, 1.05 * _data_t_max(data), 120)
    I, _, _ = curves(sub, t)
    qI = quantiles(I)
    sig = sigma_vs_ic_band(sub)
    kpa = "sigma_kPa" in sig
    qs = sig["sigma_kPa" if kpa else "sigma_ratio"]
    S = len(post.series)
    f1, a1 = _grid_axes(plt, S)
    f2, a2 = _grid_axes(plt, S)
    for s, name in enumerate(post.series):
        a = a1[s]
        a.fill_between(t, qI[3, s], qI[4, s], alpha=0.2, color="C0", label="90 %")
        a.fill_between(t, qI[1, s], qI[2, s], alpha=0.4, color="C0", label="50 %")
        a.plot(t, qI[0, s], color="C0", label="median")
        m = data.ic_series == s
        if m.any():
            se = np.where(np.isfinite(data.ic_se[m]), data.ic_se[m], 0.0)
            a.errorbar(data.ic_t[m], data.ic_obs[m], yerr=se, fmt="o", ms=3, color="k",
                       label="replicate means")
        rec = _sample_ic_rows(data, s)
        if rec.any():
            a.plot(data.st_t[rec], data.st_ic_obs[rec], ".", ms=3, color="k", alpha=0.6,
                   label="samples")
        a.set_title(name, fontsize=9)
        a.set_xlabel("t (h)")
        a.set_ylabel("I_c")
        b = a2[s]
        x = sig["I_c"]
        b.fill_between(x, qs[3, s], qs[4, s], alpha=0.2, color="C1")
        b.fill_between(x, qs[1, s], qs[2, s], alpha=0.4, color="C1")
        b.plot(x, qs[0, s], color="C1")
        m = data.st_series == s
        b.scatter(data.st_ic_obs[m], data.st_sigma[m], s=6, color="k")
        b.set_yscale("log")
        b.set_title(name, fontsize=9)
        b.set_xlabel("I_c")
        b.set_ylabel("sigma (kPa)" if kpa else "sigma / sigma_L")
    a1[0].legend(fontsize=7)
    f1.suptitle("I_c(t): posterior median, 50/90 % bands, data (± standard error)")
    f2.suptitle("strength vs I_c: posterior median, 50/90 % bands, samples")
    f1.set_layout_engine("tight")
    f2.set_layout_engine("tight")
    return f1, f2


SYNTHETIC_LABEL = "SYNTHETIC DATA (generated by the model, not measurements)"


def label_synthetic(fig, synthetic) -> None:
    """Stamp a figure whose data are synthetic, so that it is never mistaken for a measurement."""
    if not bool(synthetic):
        return
    # The label gets its own strip above the title (it overlapped a centred suptitle).
    strip = 16.0 / (72.0 * fig.get_figheight())  # 16 pt of the figure's height
    fig.text(0.005, 1.0 - 0.15 * strip, SYNTHETIC_LABEL, ha="left", va="top", fontsize=8,
             color="C3")
    title = fig.get_suptitle()
    top = 1.0 - strip
    if title:
        fig.suptitle(title, y=top, va="top")
        top -= 20.0 / (72.0 * fig.get_figheight())  # the title's line (12 pt) and its gap
    fig.set_layout_engine("tight", rect=(0.0, 0.0, 1.0, top))


def residual_figure(idata):
    """Probability integral transform of every observation (its rank among its posterior
    predictive draws over their number) against drying time, by site and series: under the
    model the points are uniform on [0, 1]; bands of points near 0 or 1 at some times show
    where the model misses. Dashed: the 99 % interval."""
    plt = _plt()
    cd, od = idata.constant_data, idata.observed_data
    sites = [(k, lab, tv, sv) for k, lab, tv, sv in (
        ("Ic_obs", "I_c table rows", "ic_t_h", "ic_series"),
        ("Ic_sample_obs", "I_c of samples", "strength_t_h", "strength_series"),
        ("sigma_obs", "strength of samples", "strength_t_h", "strength_series"))
        if f"rank_{k}" in cd.data_vars and k in od.data_vars]
    fig, axes = plt.subplots(1, max(len(sites), 1), figsize=(4.2 * max(len(sites), 1), 3.2),
                             squeeze=False)
    for a, (k, lab, tv, sv) in zip(axes[0], sites, strict=False):
        r = np.asarray(cd[f"rank_{k}"].values, float)
        n = float(cd[f"rank_{k}"].attrs["n_draws"])
        t = np.asarray(cd[tv].values, float)
        ser = np.asarray(cd[sv].values).astype(str)
        seen = r >= 0
        for i, name in enumerate(dict.fromkeys(ser[seen])):
            m = seen & (ser == name)
            a.plot(t[m], (r[m] + 0.5) / (n + 1), ".", ms=3, color=f"C{i % 10}", label=name)
        for y in (0.005, 0.995):
            a.axhline(y, ls="--", lw=0.8, color="0.4")
        a.set_ylim(0, 1)
        a.set_xlabel("t (h)")
        a.set_ylabel("PIT")
        a.set_title(lab, fontsize=9)
    if sites:
        axes[0][0].legend(fontsize=6, ncol=2)
    fig.suptitle("posterior predictive PIT by time and series (uniform under the model)")
    fig.set_layout_engine("tight")
    return fig


def _hierarchy_prior_draws(cond, pri: dict, rc: dict, n: int, rng) -> dict:
    """Joint prior draws of the conditions hierarchy: the map's coefficients and new series
    effects through :func:`~._hierarchy.map_kinetics` (eqs. H1–H3), bonds shared or per
    material (eq. H5) given per series."""

    from ._hierarchy import map_kinetics_draws, surface_sites
    from ._priors import numpy_draws

    M, S = len(cond.materials), len(cond.series)
    per_m, shared, effects = surface_sites(str(rc.get("surface", "dirichlet")),
                                           bool(rc.get("size_exponent", False)))
    coef = {name: numpy_draws(pri[name], (n, M) if name in per_m else (n,), rng)
            for name in (*per_m, *shared)}
    z = {e: rng.standard_normal((n, S)) for e in effects}
    d_law = str(rc.get("d_law", "vapour_pressure"))
    D, x = map_kinetics_draws(coef, cond, z, d_law=d_law)
    per = rc.get("bonds") == "material"
    bonds = {b: (numpy_draws(pri[b], (n, M), rng)[:, cond.material] if per
                 else numpy_draws(pri[b], (n,), rng)) for b in ("i_T", "k")}
    return {**bonds, "D": np.asarray(D), "x": np.asarray(x)}  # x: t_T, or h (flux law)


def prior_predictive_figure(cal, n_draws: int = 200, seed: int = 0):
    """What the priors imply before the data (issue 16): I_c(t) and σ(t) of every series
    under ``n_draws`` joint draws of the priors (:data:`~._priors` table, the same
    distributions the model samples), 50/90 % bands and five single draws, with the data
    on top."""
    import jax
    import jax.numpy as jnp

    from ._model import DIFFUSION_SITES, SURFACE_SITES, forward
    from ._predict import draw_law
    from ._priors import numpy_draws

    plt = _plt()
    data, pri = cal.data, cal.priors
    rc = cal.attrs.get("run_config", {})
    surface = str(rc.get("surface", "dirichlet"))
    rng = np.random.default_rng(seed)
    S = len(data.series)
    if rc.get("hierarchy") == "conditions":  # D, t_T from the map's priors (eqs. H1–H5)
        th = _hierarchy_prior_draws(data.conditions, pri, rc, n_draws, rng)
    else:
        th = {"i_T": numpy_draws(pri["i_T"], (n_draws,), rng),
              "k": numpy_draws(pri["k"], (n_draws,), rng),
              "D": numpy_draws(pri["D_mm2_per_h"], (n_draws, S), rng),
              "x": numpy_draws(pri[SURFACE_SITES[surface]], (n_draws, S), rng)}  # t_T or h
    kpa = data.unit == "kPa"
    sL = numpy_draws(pri["sigma_L_kPa"], (n_draws,), rng) if kpa else np.ones(n_draws)
    diffusion = str(rc.get("diffusion", "constant"))  # eq. K11: each draw its i_max, m
    dv = [numpy_draws(pri[n], (n_draws,), rng) for n in DIFFUSION_SITES[diffusion]]
    t = jnp.linspace(0.0, 1.05 * _data_t_max(data), 100)
    kw = dict(R_mm=data.R_mm, n_nodes=int(rc.get("n_nodes", 32)),
              smoothing=float(rc.get("smoothing", 0.002)),
              law=str(rc.get("law", "field")), surface=surface)
    I, r, _, ok = jax.jit(jax.vmap(lambda a, b, c, d, *v: forward(
        a, b, c, d, t, **kw, **{"solver": "exact", **draw_law(diffusion, v)})))(
        *(jnp.asarray(th[k]) for k in ("i_T", "D", "x", "k")), *map(jnp.asarray, dv))
    I, sig = np.asarray(I), np.asarray(r) * sL[:, None, None]
    good = np.asarray(ok).all(axis=1) & np.isfinite(I).all(axis=(1, 2))
    I, sig = I[good], sig[good]
    fig, axes = plt.subplots(2, S, figsize=(3.2 * S, 5.6), squeeze=False)
    tt = np.asarray(t)
    for s, name in enumerate(data.series):
        for row, (y, lab) in enumerate(((I[:, s], "I_c"),
                                        (sig[:, s], "sigma (kPa)" if kpa else "sigma/sigma_L"))):
            a = axes[row][s]
            q = np.percentile(y, [5, 25, 50, 75, 95], axis=0)
            a.fill_between(tt, q[0], q[4], alpha=0.2, color="C2", label="prior 90 %")
            a.fill_between(tt, q[1], q[3], alpha=0.4, color="C2", label="prior 50 %")
            for j in range(min(5, y.shape[0])):
                a.plot(tt, y[j], lw=0.6, color="C2", alpha=0.8)
            if row == 0:
                m = data.ic_series == s
                a.plot(data.ic_t[m], data.ic_obs[m], "o", ms=3, color="k", label="data")
                rec = _sample_ic_rows(data, s)
                a.plot(data.st_t[rec], data.st_ic_obs[rec], ".", ms=2, color="k", alpha=0.5)
            else:
                m = (data.st_series == s) & data.st_has_t
                a.plot(data.st_t[m], data.st_sigma[m], ".", ms=2, color="k", alpha=0.5)
                a.set_yscale("log")
            a.set_title(name, fontsize=9)
            a.set_xlabel("t (h)")
            a.set_ylabel(lab)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"prior predictive: {int(good.sum())} joint draws of the priors, "
                 "before the data")
    fig.set_layout_engine("tight")
    return fig


def calibration_figures(cal, out_dir) -> None:
    from pathlib import Path

    plt = _plt()
    out_dir = Path(out_dir)
    figs = {"trace.png": trace_figure(cal.idata), "pair.png": pair_figure(cal.idata)}
    f1, f2 = fit_figures(cal)
    figs["fit_Ic.png"] = f1
    figs["fit_sigma.png"] = f2
    if any(v.startswith("rank_") for v in cal.idata.constant_data.data_vars):
        figs["fit_residuals.png"] = residual_figure(cal.idata)
    figs["prior_predictive.png"] = prior_predictive_figure(cal)
    synthetic = cal.idata.posterior.attrs.get("synthetic", False)
    for name, fig in figs.items():
        label_synthetic(fig, synthetic)
        fig.savefig(out_dir / name, dpi=100)
        plt.close(fig)


def prediction_figure(post, bands, sig, prof=None):
    plt = _plt()
    qs = ["I_c", "sigma_kPa" if "sigma_kPa" in bands else "sigma_ratio", "r_T_mm"]
    ncol = 4 if prof is not None else 3
    fig, ax = plt.subplots(1, ncol, figsize=(4 * ncol, 3.2), squeeze=False)
    ax = ax[0]
    t = bands["t_h"]
    for s, name in enumerate(post.series):
        for a, q in zip(ax[:2], qs[:2], strict=False):
            b = bands[q]
            a.fill_between(t, b[5, s], b[6, s], alpha=0.15, color=f"C{s}")
            a.fill_between(t, b[1, s], b[2, s], alpha=0.35, color=f"C{s}")
            a.plot(t, b[0, s], color=f"C{s}", label=name)
        b = bands["r_T_mm"]
        ax[2].fill_between(t, b[3, s], b[4, s], alpha=0.25, color=f"C{s}")
        ax[2].plot(t, b[0, s], color=f"C{s}")
        if prof is not None:
            for ti in range(len(prof["t_h"])):
                ax[3].plot(prof["r_mm"], prof["i_c"][0, s, ti], color=f"C{s}", lw=0.8)
    ax[0].set_ylabel("I_c")
    ax[1].set_ylabel(qs[1])
    ax[1].set_yscale("log")
    ax[2].set_ylabel("r_T (mm)")
    for a in ax[:3]:
        a.set_xlabel("t (h)")
    if prof is not None:
        ax[3].set_xlabel("r (mm)")
        ax[3].set_ylabel("i_c(r), median")
    ax[0].legend(fontsize=6)
    fig.suptitle("posterior median with 50 % and 95 % bands (90 % for r_T)")
    fig.set_layout_engine("tight")
    label_synthetic(fig, post.attrs.get("synthetic", False))
    return fig
