"""Single-bond laws (docs/model.md §5): smoothed Heaviside, adhesion law, capillary force."""

from __future__ import annotations

import math

from .._jax import jax, jnp


def smooth_heaviside(x, eps: float = 0.0) -> jax.Array:
    """One-sided smoothed Heaviside ``H_ε`` (eq. B2).

    ``H_ε(x) = 0`` for ``x ≤ 0``, ``3y² − 2y³`` with ``y = x/ε`` on ``0 < x < ε`` and 1 for
    ``x ≥ ε``: C¹, and exactly the sharp step for ``ε = 0``. The smoothing is one-sided so that
    bonds below ``i_T`` stay purely capillary (the paper's ``f = f_L`` for ``i_c ≤ i_T``) and
    the strength ratio is exactly 1 before onset; it differs from the sharp law by at most ε
    in ``(i_c − i_T) H``.
    """
    x = jnp.asarray(x)
    if eps == 0.0:
        return jnp.where(x > 0, 1.0, 0.0)
    y = jnp.clip(x / eps, 0.0, 1.0)
    return y * y * (3.0 - 2.0 * y)


def cemented_excess(i_c, i_T, eps: float = 0.0) -> jax.Array:
    """``(i_c − i_T) H_ε(i_c − i_T)``: the cemented part of a bond's index (eqs. B1–B2)."""
    x = jnp.asarray(i_c) - i_T
    return x * smooth_heaviside(x, eps)


def bond_force(i_c, i_T, f_L, f_S, eps: float = 0.0) -> jax.Array:
    """Parametric adhesion law ``f^Y = f_L + H(i_c − i_T)(i_c − i_T)/(1 − i_T)(f_S − f_L)``.

    Eq. B1 (paper eq. loi_evolutive), with the smoothed Heaviside of eq. B2 for ``eps > 0``.
    Forces in any unit (the result has the unit of ``f_L``).
    """
    return f_L + cemented_excess(i_c, i_T, eps) / (1.0 - i_T) * (f_S - f_L)


def capillary_force(gamma, theta_deg, a_mm) -> jax.Array:
    """Capillary debonding force at contact ``f_L = 2π γ cosθ a`` in newtons (eq. B3).

    Paper eq. fYL for two equal spheres of radius ``a`` (mm); ``gamma`` in N/m. For unequal
    spheres use ``a = 2 a₁a₂/(a₁ + a₂)`` (Derjaguin), which reduces to ``a`` for equal ones.
    """
    return 2.0 * math.pi * gamma * jnp.cos(jnp.deg2rad(theta_deg)) * jnp.asarray(a_mm) * 1e-3


def empirical_index(t_h, t_d) -> jax.Array:
    """The paper's empirical fit ``I_c = 1 − exp(−t/t_d)`` (eq. K6, paper eq. ict)."""
    return -jnp.expm1(-jnp.asarray(t_h) / t_d)
