"""Surface histories ``i_c(R, t)`` (docs/model.md eqs. K2, K3).

A history is a pytree with ``__call__(t_h) -> value`` in physical time (hours). Its leaves
(rates, break times) are traced, so they can be calibrated or optimised through diffrax.
"""

from __future__ import annotations

import equinox as eqx

from .._jax import jax, jnp


class ExponentialSurface(eqx.Module):
    """The paper's law ``i(R, t) = 1 − (1 − i_T)^{t/t_T} = 1 − e^{−βt}`` (eq. K2).

    Attributes:
        beta: surface rate β (1/h); ``Params.beta`` gives it from ``i_T`` and ``t_T``.
    """

    beta: jax.Array | float

    def __call__(self, t_h):
        return -jnp.expm1(-self.beta * jnp.asarray(t_h))

    def cumulative_rate(self, t_h):
        return self.beta * jnp.asarray(t_h)


class PiecewiseRateSurface(eqx.Module):
    """First-order surface drying with a piecewise-constant rate (eq. K3).

    ``i(R, t) = 1 − exp(−B(t))`` with ``B(t) = ∫₀ᵗ β(t') dt'`` and ``β = betas[k]`` on
    ``[t_breaks[k−1], t_breaks[k])``. A drying schedule (piecewise T and RH) maps to such a
    history; with one piece it is :class:`ExponentialSurface`.

    Attributes:
        t_breaks: interior break times (K − 1,), ascending (h).
        betas: rates on the K pieces (K,) (1/h).
    """

    t_breaks: jax.Array
    betas: jax.Array

    def __init__(self, t_breaks, betas):
        self.t_breaks = jnp.atleast_1d(jnp.asarray(t_breaks, dtype=float))
        self.betas = jnp.atleast_1d(jnp.asarray(betas, dtype=float))

    def cumulative_rate(self, t_h):
        t = jnp.asarray(t_h)
        edges = jnp.concatenate([jnp.zeros(1), self.t_breaks])
        ends = jnp.concatenate([self.t_breaks, jnp.full(1, jnp.inf)])
        # Time spent in each piece up to t, summed with its rate.
        dt = jnp.clip(t[..., None], edges, ends) - edges
        return jnp.sum(dt * self.betas, axis=-1)

    def __call__(self, t_h):
        return -jnp.expm1(-self.cumulative_rate(t_h))
