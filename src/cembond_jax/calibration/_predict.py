"""Posterior predictions: bands of I_c(t), σ/σ_L(t) (σ in kPa when calibrated), r_T(t),
the σ^Y(I_c) band and the profiles i_c(r) at chosen times.

Bands are quantiles over posterior draws of the *model curves* (parameter uncertainty);
they do not include the measurement noise of a new sample (the posterior predictive of
the observations is in ``posterior.nc``, group ``posterior_predictive``).
"""

from __future__ import annotations

import numpy as np

from .._errors import UserError
from ._posterior import Posterior, decode_attr, posterior_from_idata, read_posterior

PROBS = (0.025, 0.05, 0.25, 0.5, 0.75, 0.95, 0.975)
BAND_COLUMNS = ("median", "lo50", "hi50", "lo90", "hi90", "lo95", "hi95")
_Q_ORDER = (3, 2, 4, 1, 5, 0, 6)  # indices of PROBS in BAND_COLUMNS order


PosteriorDraws = Posterior  # the predictions take the one reader's Posterior


def draws_from_idata(idata) -> Posterior:
    """The posterior's draws, resampled to follow the mode weights (eq. W2)."""
    return posterior_from_idata(idata).resampled()


def load_posterior(path) -> Posterior:
    """Read ``posterior.nc`` (:func:`read_posterior`) for predictions (resampled draws).

    Predictions use the exact path (same model, ~µs per curve) on the calibration's grid,
    smoothing, strength law and surface law; under a diffusion law that only diffrax solves
    (pore clogging, eq. K11) diffrax with that law, each draw its own ``i_max`` and ``m``
    (:func:`draw_law`).
    """
    return read_posterior(path).resampled()


def draw_law(diffusion: str, values) -> dict:
    """``simulate``'s options for one draw's diffusion law (eq. K11): ``{}`` (exact path)
    for constant ``D``, else ``solver="diffrax"`` and ``diffusion=`` the law of ``values``
    (the draw's sites, :data:`~._model.DIFFUSION_SITES`)."""
    from ._model import diffusion_of

    law = diffusion_of(diffusion, values)
    return {} if law is None else {"solver": "diffrax", "diffusion": law}


def _curves_fn(n_nodes: int, smoothing: float, R_mm: float, law: str, surface: str,
               diffusion: str, batch: int):
    """jit-compiled: draws → I_c, ratio, r_T (n, S, T), by the calibration's :func:`forward`
    (one ``simulate`` per series), ``batch`` draws at a time (the fields, n × S × T × (N + 1),
    are never all in memory)."""
    import jax

    from ._model import forward

    def one(args, t):
        i_T, D, x, k, *dv = args  # D, x (t_T or h): (S,); dv: the diffusion law's sites
        I, ratio, rT, _ = forward(i_T, D, x, k, t, R_mm=R_mm, n_nodes=n_nodes,
                                  smoothing=smoothing, law=law, surface=surface,
                                  **{"solver": "exact", **draw_law(diffusion, dv)})
        return I, ratio, rT

    @jax.jit
    def run(t, i_T, D, x, k, *dv):
        m = max(1, batch // D.shape[1])
        return jax.lax.map(lambda a: one(a, t), (i_T, D, x, k, *dv),
                           batch_size=min(m, i_T.shape[0]))

    return run


_CACHE: dict = {}


def curves(post: PosteriorDraws, t_h, *, batch: int = 500):
    """Model curves of every draw and series at ``t_h``: I_c, ratio, r_T as NumPy (n, S, T)."""
    import jax.numpy as jnp

    key = (post.n_nodes, post.smoothing, post.R_mm, post.law, post.surface, post.diffusion,
           batch)
    fn = _CACHE.get(key)
    if fn is None:
        fn = _CACHE[key] = _curves_fn(*key)
    t = jnp.asarray(np.atleast_1d(np.asarray(t_h, float)))
    out = fn(t, jnp.asarray(post.i_T), jnp.asarray(post.D), jnp.asarray(post.surface_values),
             jnp.asarray(post.k), *map(jnp.asarray, post.diffusion_values))
    return tuple(np.asarray(o) for o in out)


def quantiles(x, axis: int = 0):
    """Band quantiles along ``axis`` in :data:`BAND_COLUMNS` order (7, …); NumPy (NaN-aware:
    a σ(I_c) curve that does not reach an I_c value is left out there)."""
    x = np.asarray(x)
    if np.isnan(x).any():
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            q = np.nanquantile(x, PROBS, axis=axis)
    else:
        q = np.quantile(x, PROBS, axis=axis)
    return q[list(_Q_ORDER)]


def check_times(times) -> np.ndarray:
    t = np.asarray(times, float).ravel()
    if t.size == 0:
        raise UserError("no prediction times given")
    if np.any(~np.isfinite(t)) or np.any(t < 0):
        raise UserError("prediction times must be finite and >= 0 h")
    return np.unique(t)


MAX_ELEMENTS = 20_000_000
"""Most draw × series × time (× node) values held at once: bands are computed over chunks of
the times, each of equal length (one compiled program), so that memory stays bounded (about
0.5 GB) however many times are asked for."""


def _time_chunks(t: np.ndarray, per_time: int):
    """``t`` in equal chunks (the last one padded with its final time) of at most
    :data:`MAX_ELEMENTS` / ``per_time`` times; yields (chunk, number of real times)."""
    m = max(1, MAX_ELEMENTS // max(per_time, 1))
    if t.size <= m:
        yield t, t.size
        return
    for a in range(0, t.size, m):
        c = t[a:a + m]
        yield np.concatenate([c, np.full(m - c.size, c[-1])]), c.size


def time_bands(post: PosteriorDraws, times) -> dict:
    """Bands over draws: {quantity: (7, S, T)} for I_c, sigma_ratio, r_T_mm, sigma_kPa."""
    t = check_times(times)
    parts: dict[str, list] = {}
    for chunk, n in _time_chunks(t, post.n * len(post.series) * 4):
        I, r, rT = (x[..., :n] for x in curves(post, chunk))
        q = {"I_c": quantiles(I), "sigma_ratio": quantiles(r), "r_T_mm": quantiles(rT)}
        if post.sigma_L is not None:
            q["sigma_kPa"] = quantiles(r * post.sigma_L[:, None, None])
        for k, v in q.items():
            parts.setdefault(k, []).append(v)
    return {"t_h": t, **{k: np.concatenate(v, axis=-1) for k, v in parts.items()}}


def sigma_vs_ic_band(post: PosteriorDraws, ic_grid=None, *, n_draws: int | None = None) -> dict:
    """σ(I_c) band: each draw's parametric curve (I_c(t), σ(t)) read at fixed I_c values."""
    import jax
    import jax.numpy as jnp

    from ._model import curve_grid

    ic_grid = np.linspace(0.0, 0.99, 100) if ic_grid is None else np.asarray(ic_grid, float)
    sel = slice(None) if n_draws is None else slice(0, n_draws)
    i_T, D, x, k = post.i_T[sel], post.D[sel], post.surface_values[sel], post.k[sel]
    dv = tuple(jnp.asarray(v[sel]) for v in post.diffusion_values)
    n, S = D.shape
    from ._model import diffusion_of, forward

    # one time grid per (draw, series); the forward runs per draw on an (S, G) grid
    tg = np.asarray(jax.vmap(lambda a, b, c, *v: curve_grid(
        a, b, c, post.R_mm, post.surface, diffusion_of(post.diffusion, v)))(
        jnp.asarray(i_T), jnp.asarray(D), jnp.asarray(x), *dv))  # (n, S, G)

    def one(args):
        a, b, c, d, tt, *v = args
        opts = {"solver": "exact", **draw_law(post.diffusion, v)}

        def per_series(a_s, bs, cs, d_s, ts):
            I, r, _, _ = forward(a_s, bs[None], cs[None], d_s, ts, R_mm=post.R_mm,
                                 n_nodes=post.n_nodes, smoothing=post.smoothing,
                                 law=post.law, surface=post.surface, **opts)
            return jnp.interp(jnp.asarray(ic_grid), I[0], r[0], right=jnp.nan)

        # i_T, k shared or per series (bonds per material, eq. H5)
        return jax.vmap(per_series)(jnp.broadcast_to(a, b.shape), b, c,
                                    jnp.broadcast_to(d, b.shape), tt)

    ratio = jax.jit(lambda *a: jax.lax.map(one, a, batch_size=500))(
        jnp.asarray(i_T), jnp.asarray(D), jnp.asarray(x), jnp.asarray(k), jnp.asarray(tg), *dv)
    ratio = np.asarray(ratio)
    out = {"I_c": ic_grid, "sigma_ratio": quantiles(ratio)}
    if post.sigma_L is not None:
        out["sigma_kPa"] = quantiles(ratio * post.sigma_L[sel][:, None, None])
    return out


def profile_bands(post: PosteriorDraws, times) -> dict:
    """Bands of the profiles i_c(r) at ``times``: (7, S, T, N + 1) and r (N + 1,) in mm."""
    import jax
    import jax.numpy as jnp

    from ._model import simulate_series

    t = check_times(times)

    def one(args, tt):
        a, b, c, d, *v = args
        opts = draw_law(post.diffusion, v)
        return jax.vmap(lambda a_s, bs, cs, d_s: simulate_series(
            a_s, bs, cs, d_s, tt, R_mm=post.R_mm, surface=post.surface, n_nodes=post.n_nodes,
            smoothing=post.smoothing, law=post.law, **opts).field)(
            jnp.broadcast_to(a, b.shape), b, c, jnp.broadcast_to(d, b.shape))

    fields = jax.jit(lambda tt, *x: jax.lax.map(lambda a: one(a, tt), x, batch_size=500))
    args = tuple(jnp.asarray(x) for x in (post.i_T, post.D, post.surface_values, post.k,
                                          *post.diffusion_values))
    per_time = post.n * len(post.series) * (post.n_nodes + 1)
    q = [quantiles(np.asarray(fields(jnp.asarray(c), *args))[:, :, :n])
         for c, n in _time_chunks(t, per_time)]
    r = np.arange(post.n_nodes + 1) / post.n_nodes * post.R_mm
    return {"t_h": t, "r_mm": r, "i_c": np.concatenate(q, axis=2)}


# --------------------------------------------------------------------------- tables


def bands_table(post: PosteriorDraws, bands: dict) -> str:
    """CSV text: series,t_h,quantity,median,lo50,hi50,lo90,hi90,lo95,hi95."""
    lines = ["series,t_h,quantity," + ",".join(BAND_COLUMNS)]
    quantities = [q for q in ("I_c", "sigma_ratio", "sigma_kPa", "r_T_mm") if q in bands]
    for si, s in enumerate(post.series):
        for q in quantities:
            b = bands[q]
            for ti, t in enumerate(bands["t_h"]):
                vals = ",".join(f"{b[j, si, ti]:.6g}" for j in range(len(BAND_COLUMNS)))
                lines.append(f"{s},{t:g},{q},{vals}")
    return "\n".join(lines) + "\n"


def sigma_table(post: PosteriorDraws, band: dict) -> str:
    q = "sigma_kPa" if "sigma_kPa" in band else "sigma_ratio"
    lines = ["series,I_c,quantity," + ",".join(BAND_COLUMNS)]
    for si, s in enumerate(post.series):
        for ii, x in enumerate(band["I_c"]):
            b = band[q][:, si, ii]
            if np.all(np.isnan(b)):
                continue
            vals = ",".join(f"{v:.6g}" for v in b)
            lines.append(f"{s},{x:g},{q},{vals}")
    return "\n".join(lines) + "\n"


def profile_table(post: PosteriorDraws, prof: dict) -> str:
    lines = ["series,t_h,r_mm," + ",".join(BAND_COLUMNS)]
    for si, s in enumerate(post.series):
        for ti, t in enumerate(prof["t_h"]):
            for ri, r in enumerate(prof["r_mm"]):
                vals = ",".join(f"{prof['i_c'][j, si, ti, ri]:.6g}"
                                for j in range(len(BAND_COLUMNS)))
                lines.append(f"{s},{t:g},{r:.6g},{vals}")
    return "\n".join(lines) + "\n"


def attrs_json(post: PosteriorDraws, key: str, default=None):
    return decode_attr(post.attrs.get(key, default))


def prediction_names(out) -> dict:
    """The files ``cembond predict --out OUT.csv`` writes beside OUT: {kind: path}."""
    from pathlib import Path

    out = Path(out)
    return {"sigma": out.with_name(out.stem + "_sigma_vs_Ic.csv"),
            "profiles": out.with_name(out.stem + "_profiles.csv"),
            "figure": out.with_name(out.stem + "_bands.png")}


def write_predictions(post: PosteriorDraws, times, out, *, profile_times=None,
                      figures: bool = True, plan=None) -> list:
    """Compute every band first, then write OUT, OUT_sigma_vs_Ic.csv, OUT_profiles.csv and
    OUT_bands.png (all or none, under the output policy of ``plan``). Returns the paths."""
    from pathlib import Path

    from .._outputs import OutputPlan, resolved

    out = Path(out)
    names = prediction_names(out)
    own = plan is None
    if own:
        plan = OutputPlan("predict")
        out = plan.file(out)
        names = {k: plan.file(v, suffixes=(".png",) if k == "figure" else (".csv",))
                 for k, v in names.items()
                 if (k != "profiles" or profile_times is not None) and (k != "figure" or figures)}
    else:  # planned by the caller, the same way
        names = {k: resolved(v) for k, v in names.items()}
        out = resolved(out)
    try:
        return _write_predictions(plan, post, times, out, names, profile_times, figures)
    finally:
        if own:
            plan.release()


def _write_predictions(plan, post, times, out, names, profile_times, figures) -> list:
    bands = time_bands(post, times)
    sig = sigma_vs_ic_band(post, n_draws=min(post.n, 1000))
    prof = profile_bands(post, profile_times) if profile_times is not None else None
    contents = {out: bands_table(post, bands), names["sigma"]: sigma_table(post, sig)}
    if prof is not None:
        contents[names["profiles"]] = profile_table(post, prof)
    if figures:
        from ._plots import prediction_figure

        fig = prediction_figure(post, bands, sig, prof)
        contents[names["figure"]] = lambda tmp: fig.savefig(tmp, format="png", dpi=110)
    return plan.write_files(contents)
