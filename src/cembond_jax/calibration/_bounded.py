"""A lognormal truncated to ``[low, high]``, unconstrained on a log scale.

NumPyro maps an interval support to the real line with a sigmoid on the *linear* scale,
which crowds a positive parameter spanning three decades into one end of the interval.
:class:`BoundedLogNormal` declares its own constraint, :data:`log_interval`, whose
bijection is ``x = exp(ln low + (ln high − ln low) · sigmoid(u))``: NUTS sees ``u``, a
log-scale coordinate that cannot leave the bounds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from jax.scipy.special import ndtr, ndtri
from numpyro.distributions import constraints, transforms
from numpyro.distributions.util import promote_shapes


class _LogInterval(constraints._Interval):
    """An interval ``[low, high]`` of positive numbers, transformed on the log scale."""


def log_interval(low, high):
    return _LogInterval(low, high)


@transforms.biject_to.register(_LogInterval)
def _transform_log_interval(constraint):
    lo = jnp.log(constraint.lower_bound)
    hi = jnp.log(constraint.upper_bound)
    return transforms.ComposeTransform(
        [
            transforms.SigmoidTransform(),
            transforms.AffineTransform(lo, hi - lo, domain=constraints.unit_interval),
            transforms.ExpTransform(domain=constraints.interval(lo, hi)),
        ]
    )


def _log_mass_np(loc, scale, low, high):
    import numpy as np
    from scipy.special import log_ndtr as lnd

    loc, scale, low, high = (np.asarray(x, dtype=float) for x in (loc, scale, low, high))
    za, zb = (np.log(low) - loc) / scale, (np.log(high) - loc) / scale
    with np.errstate(divide="ignore"):
        return np.where(
            za > 0,
            lnd(-za) + np.log1p(-np.exp(lnd(-zb) - lnd(-za))),
            lnd(zb) + np.log1p(-np.exp(lnd(za) - lnd(zb))),
        )


class BoundedLogNormal(dist.Distribution):
    """``ln x ~ Normal(loc, scale)`` truncated to ``low ≤ x ≤ high`` (``0 < low < high``)."""

    arg_constraints = {
        "loc": constraints.real,
        "scale": constraints.positive,
        "low": constraints.positive,
        "high": constraints.positive,
    }
    reparametrized_params = ["loc", "scale"]

    def __init__(self, loc, scale, low, high, *, validate_args=None):
        self.loc, self.scale, self.low, self.high = promote_shapes(
            jnp.asarray(loc, float), jnp.asarray(scale, float), jnp.asarray(low, float),
            jnp.asarray(high, float)
        )
        batch_shape = jax.lax.broadcast_shapes(
            jnp.shape(self.loc), jnp.shape(self.scale), jnp.shape(self.low), jnp.shape(self.high)
        )
        self._support = log_interval(self.low, self.high)
        try:  # constant parameters (the priors table): the normaliser in NumPy, once
            self._log_mass_const = _log_mass_np(loc, scale, low, high)
        except (TypeError, jax.errors.ConcretizationTypeError):
            self._log_mass_const = None
        super().__init__(batch_shape=batch_shape, validate_args=validate_args)

    @constraints.dependent_property(is_discrete=False, event_dim=0)
    def support(self):
        return self._support

    def _z(self, x):
        return (jnp.log(x) - self.loc) / self.scale

    @property
    def _log_mass(self):
        if self._log_mass_const is not None:
            return self._log_mass_const
        from ._likelihood import _log_ndtr_diff

        return _log_ndtr_diff(self._z(self.low), self._z(self.high))  # log(Φ(zb) − Φ(za))

    def sample(self, key, sample_shape=()):
        shape = sample_shape + self.batch_shape
        u = jax.random.uniform(key, shape, minval=1e-12, maxval=1.0 - 1e-12)
        pa, pb = ndtr(self._z(self.low)), ndtr(self._z(self.high))
        z = ndtri(pa + u * (pb - pa))
        return jnp.clip(jnp.exp(self.loc + self.scale * z), self.low, self.high)

    def log_prob(self, value):
        z = self._z(value)
        lp = (
            -0.5 * z**2
            - jnp.log(self.scale)
            - 0.5 * jnp.log(2 * jnp.pi)
            - jnp.log(value)
            - self._log_mass
        )
        inside = (value >= self.low) & (value <= self.high)
        return jnp.where(inside, lp, -jnp.inf)

    def tree_flatten(self):  # pragma: no cover - numpyro internals
        return super().tree_flatten()


class ConstBeta(dist.Beta):
    """``Beta(a, b)`` with constant parameters: the normaliser computed once in NumPy, so
    that the compiled log density stays small (lgamma is costly to compile)."""

    def __init__(self, a: float, b: float, *, validate_args=None):
        from scipy.special import betaln

        super().__init__(a, b, validate_args=validate_args)
        self._a, self._b = float(a), float(b)
        self._lbeta = float(betaln(self._a, self._b))

    def log_prob(self, value):
        return (self._a - 1.0) * jnp.log(value) + (self._b - 1.0) * jnp.log1p(-value) \
            - self._lbeta
