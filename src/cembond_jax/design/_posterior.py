"""A fixed set of posterior draws of one series for design.

The calibration's one reader (:func:`cembond_jax.calibration.read_posterior`) reads
``posterior.nc``; design keeps ``n_draws`` draws of one series chosen once with a fixed seed
(following the mode weights, eq. W2), so the objective is a deterministic, differentiable
function of the design, and evaluates them with the run's grid, smoothing and strength law.
"""

from __future__ import annotations

import os

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp
from .._params import Params
from ..calibration import Posterior, posterior_from_idata, read_posterior


class PosteriorDraws(eqx.Module):
    """Posterior draws of one series, with the reference conditions they were calibrated at.

    Attributes:
        params: :class:`Params` whose fields are arrays (n_draws,); ``R`` holds the reference R.
        sigma_L_kPa: capillary strength per draw (n_draws,) or ``None``.
        T_ref, RH_ref, R_ref: reference drying conditions (°C, fraction, mm).
        series: name of the series the draws belong to.
        synthetic: the posterior was calibrated on synthetic data (labelled in outputs).
        n_nodes, smoothing, law: the calibration's grid, Heaviside width and strength law.
    """

    params: Params
    sigma_L_kPa: jax.Array | None
    T_ref: float = eqx.field(static=True, default=20.0)
    RH_ref: float = eqx.field(static=True, default=0.43)
    R_ref: float = eqx.field(static=True, default=12.5)
    series: str = eqx.field(static=True, default="")
    synthetic: bool = eqx.field(static=True, default=False)
    n_nodes: int = eqx.field(static=True, default=32)
    smoothing: float = eqx.field(static=True, default=0.002)
    law: str = eqx.field(static=True, default="field")

    @property
    def n(self) -> int:
        return int(np.shape(self.params.i_T)[0])


def select_draws(
    post: Posterior, *, series: str | None = None, n_draws: int = 64, seed: int = 0,
    source: str = "posterior",
) -> PosteriorDraws:
    """Pick ``n_draws`` draws (without replacement when possible, seeded) of one series.

    Under the conditions hierarchy the reference conditions are the series' own
    (``Posterior.hierarchy``), not the campaign's: its draws of ``D`` and ``t_T`` hold
    there. (Designing with the calibrated map and a new series effect is not built.)

    Raises:
        UserError: a flux-law posterior (design needs the schedule form of the flux law,
            docs/model.md eq. K10's note, which is not built yet), or a hierarchical
            series dried at a flow other than 1.
    """
    if post.settings.surface != "dirichlet":
        raise UserError(f"{source}: design cannot use a posterior calibrated with surface "
                        f"{post.settings.surface!r}: the schedule form of the flux law (h "
                        "following T, RH and flow) is not built yet; calibrate with "
                        "--surface dirichlet")
    j = post.series_index(series, source)
    rng = np.random.default_rng(seed)
    idx = rng.choice(post.n, size=n_draws, replace=n_draws > post.n, p=post.weights)
    p, st = post.params, post.settings
    params = Params(
        i_T=jnp.asarray(p.i_T[idx]),
        D=jnp.asarray(p.D[idx, j]),
        t_T=jnp.asarray(p.t_T[idx, j]),
        k=jnp.asarray(p.k[idx]),
        R=jnp.full(n_draws, st.R_mm),
    )
    sL = None if post.sigma_L is None else jnp.asarray(post.sigma_L[idx])
    T_ref, RH_ref = st.T_C, st.RH
    if post.hierarchy is not None:  # the series' D, t_T are those of its own conditions
        c = post.hierarchy["series"][st.series[j]]
        if c["flow"] != 1.0:
            raise UserError(f"{source}: series {st.series[j]!r} was dried at flow "
                            f"{c['flow']:g}; design maps from flow 1 only")
        T_ref, RH_ref = c["T_C"], c["RH"]
    return PosteriorDraws(params, sL, T_ref, RH_ref, st.R_mm, st.series[j], st.synthetic,
                          st.n_nodes, st.smoothing, st.law)


def draws_from_inference_data(
    idata, *, series: str | None = None, n_draws: int = 64, seed: int = 0, source: str = "posterior"
) -> PosteriorDraws:
    """:func:`select_draws` of an InferenceData."""
    post = posterior_from_idata(idata, source=source)
    return select_draws(post, series=series, n_draws=n_draws, seed=seed, source=source)


def load_posterior(
    path: str | os.PathLike, *, series: str | None = None, n_draws: int = 64, seed: int = 0
) -> PosteriorDraws:
    """Read ``posterior.nc`` (ArviZ InferenceData) and pick a fixed, seeded set of draws.

    Args:
        path: the calibration's ``posterior.nc``.
        series: the series whose ``D`` and ``t_T`` to use (default: the first).
        n_draws: number of draws over which design expectations are taken.
        seed: seeds the choice of draws.
    """
    if n_draws < 2:
        raise UserError(f"--draws must be >= 2, got {n_draws}")
    post = read_posterior(path)
    return select_draws(post, series=series, n_draws=n_draws, seed=seed, source=os.fspath(path))
