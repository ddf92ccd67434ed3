"""The report's own figures (priors against posteriors, prediction bands), and embedding."""

from __future__ import annotations

import base64
import io
from pathlib import Path

import numpy as np


def png_data_uri(src) -> str:
    """A ``data:image/png;base64,…`` URI of a PNG file or of a matplotlib figure (closed)."""
    if isinstance(src, (str, Path)):
        raw = Path(src).read_bytes()
    else:
        from ..calibration.internal import plt as _plt

        buf = io.BytesIO()
        src.savefig(buf, format="png", dpi=90)
        _plt().close(src)
        raw = buf.getvalue()
    return "data:image/png;base64," + base64.b64encode(raw).decode("ascii")


def prior_table(priors: dict | None) -> dict:
    """Prior objects of run.json's ``priors`` entry ({} when not recorded)."""
    from ..calibration.internal import Prior

    out = {}
    for name, spec in (priors or {}).items():
        spec = dict(spec)
        out[name] = Prior(spec.pop("dist"), spec)
    return out


def prior_posterior_figure(idata, priors: dict, synthetic: bool, n_prior: int = 20000):
    """One panel per scalar parameter: prior density (grey) against the posterior of each
    series (colours, mode-weighted like summary.csv); log axis for the positive ones."""
    from matplotlib.ticker import NullFormatter

    from ..calibration.internal import (
        EFFECTS,
        PARAM_ORDER,
        label_synthetic,
        numpy_draws,
        resample_index,
    )
    from ..calibration.internal import grid_axes as _grid_axes
    from ..calibration.internal import plt as _plt

    plt = _plt()
    post = idata.posterior
    # the standardised series effects (eq. H3) are N(0, 1) a priori: their panels say little
    names = [n for n in PARAM_ORDER if n in post.data_vars
             and n not in ("I_c_true", *EFFECTS)]
    idx = resample_index(idata)  # several modes: draws follow the mode weights (eq. W2)

    def flat(v):
        x = np.asarray(v.transpose("chain", "draw").values, float).ravel()
        return x if idx is None else x[idx]

    fig, ax = _grid_axes(plt, len(names), w=3.2, h=2.4)
    rng = np.random.default_rng(0)
    first_per = next((n for n in names if "series" in post[n].dims), None)
    for a, name in zip(ax, names, strict=False):
        v = post[name]
        dim = next((d for d in v.dims if d not in ("chain", "draw")), None)  # series, material
        cols = ([(str(s), flat(v.sel({dim: s}))) for s in v.coords[dim].values]
                if dim else [("posterior", flat(v))])
        pri = priors.get(name)
        allv = np.concatenate([c for _, c in cols])
        logx = name not in ("i_T",) and np.all(allv > 0)
        prior_x = None if pri is None else np.asarray(numpy_draws(pri, (n_prior,), rng), float)
        both = allv if prior_x is None else np.concatenate([allv, prior_x])
        lo, hi = np.quantile(both, [0.001, 0.999])
        if logx:
            lo, hi = max(lo, 1e-12), max(hi, 2e-12)
        bins = np.geomspace(lo, hi, 60) if logx else np.linspace(lo, hi, 60)
        if prior_x is not None:
            a.hist(prior_x, bins=bins, density=True, color="0.75", label="prior")
        for i, (lab, x) in enumerate(cols):
            a.hist(x, bins=bins, density=True, histtype="step", color=f"C{i}", label=lab)
        if logx:
            a.set_xscale("log")
            a.xaxis.set_minor_formatter(NullFormatter())
        if name == first_per:
            a.legend(fontsize=6)
        a.set_yticks([])
        a.set_title(name + ("" if pri is not None else " (prior not recorded)"), fontsize=9)
    ax[0].legend(fontsize=6)
    fig.suptitle("priors (grey) against posteriors")
    fig.set_layout_engine("tight")
    label_synthetic(fig, synthetic)
    return fig


def prediction_bands_figure(idata, n_draws: int = 400, n_times: int = 120):
    """The bands of ``cembond predict`` (I_c, σ, r_T against t) on ``n_draws`` draws (the
    draws and time grid of the fit figures, so that the compiled curves are reused)."""
    from ..calibration.internal import (
        draws_from_idata,
        prediction_figure,
        sigma_vs_ic_band,
        subsample,
        time_bands,
    )

    post = subsample(draws_from_idata(idata), n_draws)
    t_obs = []
    cd = getattr(idata, "constant_data", None)
    for name in ("ic_t_h", "strength_t_h"):
        if cd is not None and name in cd.data_vars:
            t_obs.append(np.asarray(cd[name].values, float))
    t_max = float(np.nanmax(np.concatenate(t_obs + [np.array([18.0])])))
    t = np.linspace(0.0, 1.05 * t_max, n_times)
    return prediction_figure(post, time_bands(post, t), sigma_vs_ic_band(post))
