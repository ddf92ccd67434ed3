"""Are the clock-node curves of eq. L1 close enough to the curves? (docs/calibration.md §1)

The likelihood takes each series' I_c and strength curves as piecewise linear in the clock ε
between the nodes of :func:`~._likelihood.clock_nodes` (eq. L1). ``clock_refine = 0``
chooses the refinement from the clock spread alone (gaps of at most
:data:`~._likelihood.CLOCK_GAP_MAX` in ln t); how far the interpolated strength is from the
curve also depends on how steep the curve is, which only the fitted parameters tell. This
module measures it at the posterior medians, at the drying times of the strength samples,
and ``diagnostics.txt`` says so when it is a sizeable part of the load scatter.
"""

from __future__ import annotations

import numpy as np

from ._likelihood import CLOCK_REFINE_MAX, clock_nodes

CLOCK_CURVE_TOL = 0.25
"""Largest interpolation error of ``ln σ`` between the clock nodes, as a fraction of
``sigma_log``, that ``diagnostics.txt`` lets pass (|ε| ≤ 2.5)."""
EPS_MAX = 2.5
"""The clock range checked, in sd: 98.8 % of the samples."""


def clock_curve_errors(data, i_T, D, x_surf, k, tau, *, clock_nodes_n: int,
                       refines, model_kw: dict) -> dict:
    """Largest ``|Δ ln σ|`` (and ``|Δ I_c|``) between the curves and their interpolation
    through ``clock_nodes(clock_nodes_n, r)`` for each ``r`` of ``refines``, over
    ``|ε| ≤ 2.5`` and the (series, time) pairs of the strength samples with a drying time.

    Returns ``{r: (max Δ ln σ, max Δ I_c, series index, time h)}`` (the worst pair)."""
    import jax.numpy as jnp

    from ._model import forward

    eps = np.linspace(-EPS_MAX, EPS_MAX, 201)
    node_sets = {int(r): clock_nodes(clock_nodes_n, int(r))[0] for r in refines}
    xs = np.unique(np.concatenate([eps, *node_sets.values()]))
    times = np.asarray(data.times, float)
    tk = (times[:, None] * np.exp(float(tau) * xs)[None, :]).ravel()
    order = np.argsort(tk)
    I, r_, _, ok = forward(jnp.asarray(i_T), jnp.asarray(D), jnp.asarray(x_surf),
                           jnp.asarray(k), jnp.asarray(tk[order]), **model_kw)
    if not bool(np.all(np.asarray(ok))):
        return {}
    inv = np.argsort(order)
    S, T = len(data.series), times.size
    I = np.asarray(I)[:, inv].reshape(S, T, xs.size)
    y = np.log(np.maximum(np.asarray(r_)[:, inv], 1e-12)).reshape(S, T, xs.size)
    keep = np.ones(data.st_series.size, bool)
    keep[np.asarray(data.latent_rows, int)] = False
    pairs = sorted({(int(s), int(t)) for s, t in zip(data.st_series[keep], data.st_tidx[keep],
                                                    strict=True)})
    if not pairs:  # every strength sample without a drying time: nothing to check
        return {}
    on_eps = np.searchsorted(xs, eps)
    out = {}
    for r, xn in node_sets.items():
        at = np.searchsorted(xs, xn)
        dy = [np.max(np.abs(np.interp(eps, xn, y[s, t, at]) - y[s, t, on_eps])) for s, t in pairs]
        dI = [np.max(np.abs(np.interp(eps, xn, I[s, t, at]) - I[s, t, on_eps])) for s, t in pairs]
        w = int(np.argmax(dy))
        out[r] = (float(dy[w]), float(max(dI)), pairs[w][0], float(times[pairs[w][1]]))
    return out


def clock_curve_lines(idata, run, data) -> list[str]:
    """A ``diagnostics.txt`` line when, at the posterior medians, the clock-node curves
    miss ``ln σ`` by more than :data:`CLOCK_CURVE_TOL` × ``sigma_log`` somewhere between
    the nodes, with the smallest ``clock_refine`` that would not (checked for the exact
    solver, constant D, independent series and shared bonds; nothing otherwise)."""
    from ._model import SURFACE_SITES

    post = idata.posterior
    site = SURFACE_SITES.get(run.surface)
    need_sites = ("i_T", "k", "D_mm2_per_h", site, "clock_sd", "sigma_log")
    if (run.clock_nodes <= 1 or run.solver != "exact" or run.diffusion != "constant"
            or run.hierarchy != "independent" or any(n not in post for n in need_sites)
            or post["i_T"].ndim != 2 or post["k"].ndim != 2):
        return []

    def med(name):
        v = np.asarray(post[name].values, float)
        return np.median(v.reshape(-1, *v.shape[2:]), axis=0)

    tau, sigma_log = float(med("clock_sd")), float(med("sigma_log"))
    refine = max(int(run.clock_refine), 1)
    cand = list(range(refine, CLOCK_REFINE_MAX + 1))
    kw = run.model_kwargs()
    model_kw = {k: kw[k] for k in ("n_nodes", "smoothing", "solver", "law", "surface")}
    model_kw["R_mm"] = data.R_mm
    err = clock_curve_errors(data, med("i_T"), med("D_mm2_per_h"), med(site), med("k"), tau,
                             clock_nodes_n=run.clock_nodes, refines=cand, model_kw=model_kw)
    if not err:
        return []
    tol = CLOCK_CURVE_TOL * sigma_log
    dy, _, s, t = err[refine]
    if dy <= tol:
        return []
    ok = [r for r in cand if err[r][0] <= tol]
    series = str(data.series[s])
    advice = (f"rerun with [model] clock_refine = {ok[0]} (max error {err[ok[0]][0]:.3f})"
              if ok else f"clock_refine = {CLOCK_REFINE_MAX} still misses by "
              f"{err[CLOCK_REFINE_MAX][0]:.3f}")
    return [f"clock nodes: at the posterior medians the strength curve through the clock "
            f"nodes (clock_refine {refine}) misses ln σ by up to {dy:.3f} between them "
            f"({dy / sigma_log:.2f} × sigma_log; series {series} at {t:g} h, |ε| ≤ "
            f"{EPS_MAX:g}): {advice} (docs/calibration.md §1, eq. L1)"]
