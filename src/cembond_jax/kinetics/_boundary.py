"""Surface laws ``i_c(R, t)`` (docs/model.md eqs. K2, K3): one protocol, two laws.

A surface law is a first-order drying history ``i(R, t) = 1 − e^{−B(t)}`` given by its
cumulative rate ``B(t) = ∫₀ᵗ β``; the rate is piecewise constant. Every solver takes the law
as an object (:class:`SurfaceLaw`) and asks it only for

* its value ``__call__(t)`` (the boundary value, eq. K3; written once, here),
* its cumulative rate ``cumulative_rate(t)`` and its pieces ``pieces()`` (the exact path:
  eq. E1 for one piece, eq. SC3 for several),
* its jump times ``jump_times()`` (diffrax steps exactly to them),
* the same law in another clock ``rescaled(time_scale)`` (``s = t/time_scale``, eq. K4).

Leaves (rates, break times) are traced, so laws can be calibrated or optimised.
"""

from __future__ import annotations

import abc

import equinox as eqx

from .._jax import jax, jnp
from .._params import Params


class SurfaceLaw(eqx.Module):
    """The surface-law protocol: first-order drying ``1 − e^{−B(t)}`` with a piecewise rate.

    A new law implements :meth:`cumulative_rate`, :meth:`pieces` and :meth:`rescaled`
    (docs/architecture.md, "Adding a surface law").
    """

    @abc.abstractmethod
    def cumulative_rate(self, t):
        """``B(t) = ∫₀ᵗ β(t') dt'`` (dimensionless), broadcast over ``t``."""

    @abc.abstractmethod
    def pieces(self) -> tuple[jax.Array, jax.Array]:
        """``(t_breaks (K − 1,), rates (K,))`` of the piecewise-constant rate."""

    @abc.abstractmethod
    def rescaled(self, time_scale) -> SurfaceLaw:
        """The same law in the clock ``s = t/time_scale``."""

    def __call__(self, t):
        """The boundary value ``1 − e^{−B(t)}`` (eq. K3)."""
        return -jnp.expm1(-self.cumulative_rate(t))

    def jump_times(self) -> jax.Array | None:
        """Times where the rate jumps (``None`` when it never does), for diffrax."""
        t_breaks = self.pieces()[0]
        return t_breaks if t_breaks.shape[-1] else None


class ExponentialSurface(SurfaceLaw):
    """The paper's law ``i(R, t) = 1 − (1 − i_T)^{t/t_T} = 1 − e^{−βt}`` (eq. K2).

    Attributes:
        beta: surface rate β (1/h); ``Params.beta`` gives it from ``i_T`` and ``t_T``.
    """

    beta: jax.Array | float

    def cumulative_rate(self, t):
        return self.beta * jnp.asarray(t)

    def pieces(self):
        beta = jnp.asarray(self.beta)
        return jnp.zeros(beta.shape + (0,)), beta[..., None]

    def rescaled(self, time_scale):
        return ExponentialSurface(self.beta * time_scale)


class PiecewiseRateSurface(SurfaceLaw):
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

    def pieces(self):
        return self.t_breaks, self.betas

    def rescaled(self, time_scale):
        return PiecewiseRateSurface(self.t_breaks / time_scale, self.betas * time_scale)


class PaperSurface(SurfaceLaw):
    """The paper's law (eq. K2) in the clock ``s = Dt/R²``: ``1 − e^{−bs}``, ``b = βR²/D``.

    The exact path's default law. Its rate (eq. K5) is read from the parameters at each use,
    as the calibration always computed it, so that its gradients (and with them the
    sampler's draws at a given seed) are unchanged to the last bit; an
    ``ExponentialSurface(params.b)`` gives the same values with gradients that differ in the
    last bit.

    Attributes:
        params: the model parameters (``i_T``, ``t_T``, ``D``, ``R`` are used).
    """

    params: Params

    def cumulative_rate(self, s):
        return self.params.b * jnp.asarray(s)

    def pieces(self):
        b = jnp.asarray(self.params.b)
        return jnp.zeros(b.shape + (0,)), b[..., None]

    def rescaled(self, time_scale):
        return ExponentialSurface(self.params.b * time_scale)
