"""Continuum references: the exact Duhamel series and the paper's product form.

With ``j_n`` the roots of ``J₀`` (physics-notes §2.1; the paper's ``αJ₁(αR) = J₀(αR)`` is a
typo for the Dirichlet problem) and ``φ_n`` of eq. E1 with ``μ_n = j_n²``:

    i(ρ, s) = g(s) − 2 Σ_n J₀(j_n ρ)/(j_n J₁(j_n)) φ_n(s)          (C1)
    I(s)    = g(s) − Σ_n 4/j_n² φ_n(s)                               (C2)

The paper's product form (its eqs. Bessel and Ic_Global, with J₀ roots)

    i_P(ρ, s) = g(s) {1 − 2 Σ_n e^{−j_n² s} J₀(j_n ρ)/(j_n J₁(j_n))}   (C3)
    I_P(s)    = g(s) {1 − 4 Σ_n e^{−j_n² s}/j_n²}                      (C4)

is not a solution of the PDE with a time-varying boundary value; it is kept as the paper's
approximation (it overestimates i_c by up to ~0.2). Both are for the paper's law (eq. K2)
only: ``g`` is :class:`ExponentialSurface` with ``b = params.b``.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.special as sp

from .._jax import jax, jnp
from .._params import Params
from ._boundary import ExponentialSurface
from ._exact import duhamel_phi


@functools.lru_cache(maxsize=8)
def bessel_roots(n_terms: int) -> np.ndarray:
    """First ``n_terms`` positive roots ``j_n`` of ``J₀``."""
    return sp.jn_zeros(0, n_terms)


def _field_coeffs(rho, n_terms):
    j = bessel_roots(n_terms)
    rho = np.atleast_1d(np.asarray(rho, dtype=float))
    return jnp.asarray(j), jnp.asarray(2.0 * sp.j0(np.outer(rho, j)) / (j * sp.j1(j)))


def series_index(params: Params, t_h, n_terms: int = 2000) -> jax.Array:
    """Exact continuum ``I_c(t)`` by the Duhamel series (eq. C2). Truncation ≈ n_terms⁻³."""
    j = jnp.asarray(bessel_roots(n_terms))
    s = params.s(jnp.atleast_1d(jnp.asarray(t_h, dtype=float)))
    g = ExponentialSurface(params.b)(s)
    return g - jnp.sum(4.0 / j**2 * duhamel_phi(params.b, s, j**2), axis=-1)


def series_field(params: Params, t_h, r_mm, n_terms: int = 4000) -> jax.Array:
    """Exact continuum ``i_c(r, t)`` (T, len(r)) by the Duhamel series (eq. C1).

    ``r_mm`` must be concrete (the Bessel values are tabulated with scipy).
    """
    rho = np.asarray(r_mm, dtype=float) / float(params.R)
    j, coef = _field_coeffs(rho, n_terms)
    s = params.s(jnp.atleast_1d(jnp.asarray(t_h, dtype=float)))
    g = ExponentialSurface(params.b)(s)
    return g[:, None] - duhamel_phi(params.b, s, j**2) @ coef.T


def product_index(params: Params, t_h, n_terms: int = 2000) -> jax.Array:
    """The paper's product form of ``I_c(t)`` with J₀ roots (eq. C4): an approximation."""
    j = jnp.asarray(bessel_roots(n_terms))
    s = params.s(jnp.atleast_1d(jnp.asarray(t_h, dtype=float)))
    g = ExponentialSurface(params.b)(s)
    return g * (1.0 - jnp.sum(4.0 / j**2 * jnp.exp(-(j**2) * s[:, None]), axis=-1))


def product_field(params: Params, t_h, r_mm, n_terms: int = 4000) -> jax.Array:
    """The paper's product form of ``i_c(r, t)`` with J₀ roots (eq. C3): an approximation."""
    rho = np.asarray(r_mm, dtype=float) / float(params.R)
    j, coef = _field_coeffs(rho, n_terms)
    s = params.s(jnp.atleast_1d(jnp.asarray(t_h, dtype=float)))
    g = ExponentialSurface(params.b)(s)
    return g[:, None] * (1.0 - jnp.exp(-(j**2) * s[:, None]) @ coef.T)


# --------------------------------------------------------------- the flux (Robin) law


def robin_roots(biot: float, n_terms: int) -> np.ndarray:
    """First ``n_terms`` positive roots of ``β J₁(β) = Bi J₀(β)`` (eq. C5; Crank §5.3).

    The n-th root lies between the (n−1)-th root of ``J₁`` (0 for n = 1) and the n-th root
    of ``J₀``; found by bisection on ``β J₁(β) − Bi J₀(β)``, which changes sign there.
    """
    lo = np.concatenate([[0.0], sp.jn_zeros(1, n_terms - 1)]) if n_terms > 1 else np.zeros(1)
    hi = sp.jn_zeros(0, n_terms)

    def f(b):
        return b * sp.j1(b) - biot * sp.j0(b)

    f_lo = f(lo)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        same = np.sign(f(mid)) == np.sign(f_lo)
        lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
    return 0.5 * (lo + hi)


def robin_series(biot: float, s, rho, n_terms: int = 4000):
    """Continuum solution of the flux law from ``u = 0`` (eqs. C5–C6; Crank eqs. 5.49–5.51).

    ``u(ρ, s) = 1 − Σ_n 2 Bi J₀(β_n ρ)/((β_n² + Bi²) J₀(β_n)) e^{−β_n² s}`` and
    ``I(s) = 1 − Σ_n 4 Bi²/(β_n² (β_n² + Bi²)) e^{−β_n² s}``. NumPy/SciPy throughout (the
    independent reference of the MOL); ``biot``, ``s`` and ``rho`` concrete.

    Returns:
        ``(field (T, len(rho)), I (T,))``.
    """
    beta = robin_roots(float(biot), n_terms)
    s = np.atleast_1d(np.asarray(s, dtype=float))
    rho = np.atleast_1d(np.asarray(rho, dtype=float))
    decay = np.exp(-np.outer(s, beta**2))
    coef = 2.0 * biot / ((beta**2 + biot**2) * sp.j0(beta))
    field = 1.0 - decay @ (coef * sp.j0(np.outer(rho, beta))).T
    index = 1.0 - decay @ (4.0 * biot**2 / (beta**2 * (beta**2 + biot**2)))
    return field, index
