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
        gamma: under the conditions hierarchy, each draw's calibrated drive exponent γ
            (n_draws,) (eqs. H1, D6); ``None``: the map is the design's assumption.
        size_exp: each draw's size exponent ρ of ``D`` (eq. H2), or ``None`` (ρ = 0).
        flow_ref: the flow factor of the reference conditions.
        d_law: the calibrated map's temperature law of ``D`` (eqs. D7–D8), or ``None``.
        calibrated: ``((name, (lo, hi)), ...)``: the range of the design variables ``T``,
            ``RH``, ``R``, ``flow`` over the calibrated series (one point for a single
            condition): a design outside it extrapolates the drying map.
        h: under the flux law (eq. K8), each draw's mass-transfer coefficient (n_draws,)
            (mm/h) at the reference conditions; then ``params.t_T`` is ``None``.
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
    gamma: jax.Array | None = None
    size_exp: jax.Array | None = None
    flow_ref: float = eqx.field(static=True, default=1.0)
    d_law: str | None = eqx.field(static=True, default=None)
    calibrated: tuple = eqx.field(static=True, default=())
    h: jax.Array | None = None

    @property
    def surface(self) -> str:
        """The calibration's surface law: ``"flux"`` or ``"dirichlet"``."""
        return "dirichlet" if self.h is None else "flux"

    @property
    def n(self) -> int:
        return int(np.shape(self.params.i_T)[0])

    @property
    def calibrated_range(self) -> dict:
        """``{name: (lo, hi)}`` of :attr:`calibrated` (empty when unknown)."""
        return dict(self.calibrated)


CALIBRATED_KEYS = (("T", "T_C"), ("RH", "RH"), ("R", "R_mm"), ("flow", "flow"))
"""Design variable ↔ condition key of the calibrated series."""


def _calibrated(conditions) -> tuple:
    """The range of each design variable over the calibrated series' conditions."""
    return tuple((v, (min(float(c[k]) for c in conditions),
                      max(float(c[k]) for c in conditions))) for v, k in CALIBRATED_KEYS)


def _column(x, j: int) -> np.ndarray:
    """Series ``j``'s draws of a bond parameter: shared (n,) or per series (n, S), eq. H5."""
    x = np.asarray(x)
    return x if x.ndim == 1 else x[:, j]


def refuse_diffusion_law(post, source: str = "posterior") -> None:
    """Design's kinetics are the constant-``D`` exact paths (E1, SC3): a posterior
    calibrated with another diffusion law (pore clogging, eq. K11) is refused."""
    if post.settings.diffusion != "constant":
        raise UserError(f"{source}: design cannot use a posterior calibrated with diffusion "
                        f"{post.settings.diffusion!r}: its kinetics (eq. M8, diffrax) under "
                        "designed conditions and schedules are not built yet; calibrate with "
                        "--diffusion constant")


def select_draws(
    post: Posterior, *, series: str | None = None, n_draws: int = 64, seed: int = 0,
    source: str = "posterior", condition: dict | None = None,
) -> PosteriorDraws:
    """Pick ``n_draws`` draws (without replacement when possible, seeded) of one series.

    Under the conditions hierarchy (docs/calibration.md §10) the design uses the
    calibrated drying map: each draw carries its ``γ`` (and ``ρ``) and the map's
    ``d_law``, and its reference conditions are those at which its ``D`` and ``t_T`` hold:

    - ``series``: a calibrated series, at its own conditions, with its own effect;
    - ``condition`` (``{"w_L": ..., "material": ...}``, checked by the caller): a new
      series, with ``D`` and ``t_T`` at the map's reference (eqs. H1–H2) and a new series
      effect ``z ~ N(0, 1)`` per draw (eq. H4, seeded), so every design quantity holds
      the between-series spread.

    Under the flux law (``--surface flux``) the draws carry ``h`` in place of ``t_T``
    (their reference value; eq. D9 maps it, eq. H6 under the hierarchy).

    Raises:
        UserError: a pore-clogging posterior (:func:`refuse_diffusion_law`); ``condition``
            on an independent-series posterior, or a hierarchical one without ``series``
            or ``condition``.
    """
    refuse_diffusion_law(post, source)
    hier = post.hierarchy
    if condition is not None and hier is None:
        raise UserError("--condition needs a posterior of the conditions hierarchy "
                        "(calibrate --hierarchy conditions); this one has independent series")
    if hier is not None and (series is None) == (condition is None):
        raise UserError(f"{source}: a conditions-hierarchy posterior needs either --series "
                        "NAME (design for a calibrated series) or --condition "
                        "'w_L=...,material=...' (design for a new series)")
    rng = np.random.default_rng(seed)
    idx = rng.choice(post.n, size=n_draws, replace=n_draws > post.n, p=post.weights)
    st = post.settings
    ref = {"T_C": st.T_C, "RH": st.RH, "flow": 1.0, "R_mm": st.R_mm}
    calibrated = _calibrated([ref])
    if condition is not None:
        from ..calibration.internal import new_series_posterior

        mref = hier["reference"]
        ref = {"T_C": mref["T_C"], "RH": mref["RH"], "flow": 1.0, "R_mm": st.R_mm}
        post = new_series_posterior(post, [{**condition, **ref}], seed=seed)
        name = f"new series w_L={condition['w_L']:g} material={condition['material']}"
        j = 0
    else:
        j = post.series_index(series, source)
        name = post.settings.series[j]
        if hier is not None:  # the series' D, t_T are those of its own conditions
            ref = hier["series"][name]
    p = post.params
    flux = post.settings.surface == "flux"
    params = Params(
        i_T=jnp.asarray(_column(p.i_T, j)[idx]),
        D=jnp.asarray(p.D[idx, j]),
        t_T=None if flux else jnp.asarray(p.t_T[idx, j]),
        k=jnp.asarray(_column(p.k, j)[idx]),
        R=jnp.full(n_draws, st.R_mm),
    )
    sL = None if post.sigma_L is None else jnp.asarray(post.sigma_L[idx])
    extra = {}
    if hier is not None:
        calibrated = _calibrated(hier["series"].values())
        dr = hier["draws"]
        extra = dict(gamma=jnp.asarray(np.asarray(dr["gamma"])[idx]), d_law=hier["d_law"],
                     size_exp=(jnp.asarray(np.asarray(dr["size_exp"])[idx])
                               if "size_exp" in dr else None))
    return PosteriorDraws(params, sL, float(ref["T_C"]), float(ref["RH"]), st.R_mm, name,
                          st.synthetic, st.n_nodes, st.smoothing, st.law,
                          flow_ref=float(ref["flow"]), calibrated=calibrated,
                          h=jnp.asarray(post.h[idx, j]) if flux else None, **extra)


def draws_from_inference_data(
    idata, *, series: str | None = None, n_draws: int = 64, seed: int = 0,
    source: str = "posterior", condition: dict | None = None,
) -> PosteriorDraws:
    """:func:`select_draws` of an InferenceData."""
    post = posterior_from_idata(idata, source=source)
    return select_draws(post, series=series, n_draws=n_draws, seed=seed, source=source,
                        condition=condition)


def load_posterior(
    path: str | os.PathLike, *, series: str | None = None, n_draws: int = 64, seed: int = 0,
    condition: dict | None = None,
) -> PosteriorDraws:
    """Read ``posterior.nc`` (ArviZ InferenceData) and pick a fixed, seeded set of draws.

    Args:
        path: the calibration's ``posterior.nc``.
        series: the series whose ``D`` and ``t_T`` to use (default: the first).
        n_draws: number of draws over which design expectations are taken.
        seed: seeds the choice of draws (and a new series' effects).
        condition: a new series of a conditions-hierarchy posterior (:func:`select_draws`).
    """
    if n_draws < 2:
        raise UserError(f"--draws must be >= 2, got {n_draws}")
    post = read_posterior(path)
    return select_draws(post, series=series, n_draws=n_draws, seed=seed, source=os.fspath(path),
                        condition=condition)
