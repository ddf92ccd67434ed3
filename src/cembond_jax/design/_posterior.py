"""A fixed set of posterior draws for design (the calibration's ``posterior.nc`` contract).

``posterior.nc`` is ArviZ InferenceData. Its ``posterior`` group holds ``i_T``, ``k``,
``D_mm2_per_h`` and ``t_T_h`` (the last two with an extra dim ``series``) and optionally
``sigma_L_kPa``; its
attrs hold the reference drying conditions ``R_mm``, ``T_C``, ``RH`` (default 12.5 mm, 20 °C,
0.43). Design expectations are taken over ``n_draws`` draws chosen once with a fixed seed, so
the objective is a deterministic, differentiable function of the design.
"""

from __future__ import annotations

import math
import os

import equinox as eqx
import numpy as np

from .._errors import UserError
from .._jax import jax, jnp
from .._params import Params

REQUIRED = ("i_T", "D_mm2_per_h", "t_T_h", "k")


class PosteriorDraws(eqx.Module):
    """Posterior draws of one series, with the reference conditions they were calibrated at.

    Attributes:
        params: :class:`Params` whose fields are arrays (n_draws,); ``R`` holds the reference R.
        sigma_L_kPa: capillary strength per draw (n_draws,) or ``None``.
        T_ref, RH_ref, R_ref: reference drying conditions (°C, fraction, mm).
        series: name of the series the draws belong to.
        synthetic: the posterior was calibrated on synthetic data (labelled in outputs).
    """

    params: Params
    sigma_L_kPa: jax.Array | None
    T_ref: float = eqx.field(static=True, default=20.0)
    RH_ref: float = eqx.field(static=True, default=0.43)
    R_ref: float = eqx.field(static=True, default=12.5)
    series: str = eqx.field(static=True, default="")
    synthetic: bool = eqx.field(static=True, default=False)

    @property
    def n(self) -> int:
        return int(np.shape(self.params.i_T)[0])


def _attr(attrs, name, default):
    v = attrs.get(name, default)
    try:
        v = float(np.asarray(v).ravel()[0])
    except (TypeError, ValueError, IndexError):
        raise UserError(f"posterior attribute {name} is not a number: {v!r}") from None
    if not math.isfinite(v):
        raise UserError(f"posterior attribute {name} must be finite, got {v}")
    return v


def draws_from_inference_data(
    idata, *, series: str | None = None, n_draws: int = 64, seed: int = 0, source: str = "posterior"
) -> PosteriorDraws:
    """Pick ``n_draws`` draws (without replacement when possible, seeded) of one series."""
    if not hasattr(idata, "posterior"):
        raise UserError(f"{source}: no posterior group")
    post = idata.posterior
    missing = [v for v in REQUIRED if v not in post.data_vars]
    if missing:
        raise UserError(f"{source}: posterior lacks variable(s) {', '.join(missing)}")
    flat = {}
    names = None
    for v in REQUIRED + ("sigma_L_kPa",):
        if v not in post.data_vars:
            continue
        da = post[v]
        if "series" in da.dims:
            names = [str(s) for s in da.coords["series"].values] if names is None else names
            if series is None:
                idx = 0
            elif series in names:
                idx = names.index(series)
            else:
                raise UserError(
                    f"{source}: series {series!r} not found; available: {', '.join(names)}"
                )
            da = da.isel(series=idx)
        extra = [d for d in da.dims if d not in ("chain", "draw")]
        if extra:
            raise UserError(f"{source}: variable {v} has unexpected dims {extra}")
        flat[v] = np.asarray(da.transpose("chain", "draw").values, dtype=float).ravel()
    total = flat["i_T"].size
    if total == 0:
        raise UserError(f"{source}: posterior has no draws")
    rng = np.random.default_rng(seed)
    from ..calibration._arviz import draw_weights

    w = draw_weights(idata)  # several modes among the chains: their mass (eq. W2)
    if w is not None and w.size != total:
        raise UserError(f"{source}: sample_stats.mode_weight does not match the draws")
    idx = rng.choice(total, size=n_draws, replace=n_draws > total, p=w)
    sel = {k: v[idx] for k, v in flat.items()}
    for v, arr in sel.items():
        if not np.all(np.isfinite(arr)):
            raise UserError(f"{source}: variable {v} has non-finite draws")
    attrs = dict(getattr(post, "attrs", {}))
    attrs.update(
        {k: v for k, v in dict(getattr(idata, "attrs", {}) or {}).items() if k not in attrs}
    )
    R_ref = _attr(attrs, "R_mm", 12.5)
    T_ref = _attr(attrs, "T_C", 20.0)
    RH_ref = _attr(attrs, "RH", 0.43)
    params = Params(
        i_T=jnp.asarray(sel["i_T"]),
        D=jnp.asarray(sel["D_mm2_per_h"]),
        t_T=jnp.asarray(sel["t_T_h"]),
        k=jnp.asarray(sel["k"]),
        R=jnp.full(n_draws, R_ref),
    )
    sL = jnp.asarray(sel["sigma_L_kPa"]) if "sigma_L_kPa" in sel else None
    chosen = series if series is not None else (names[0] if names else "")
    synthetic = bool(np.asarray(attrs.get("synthetic", False)).ravel()[0])
    return PosteriorDraws(params, sL, T_ref, RH_ref, R_ref, chosen, synthetic)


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
    path = os.fspath(path)
    if not os.path.exists(path):
        raise UserError(f"{path}: no such file")
    from ..calibration._arviz import from_netcdf

    try:
        idata = from_netcdf(path)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad file
        raise UserError(f"{path}: not a readable InferenceData file ({exc})") from None
    return draws_from_inference_data(idata, series=series, n_draws=n_draws, seed=seed, source=path)
