"""Exact propagator of the semi-discrete system for the exponential surface law.

For ``g(s) = 1 − e^{−bs}`` and ``u(0) = 0`` the MOL system ``u' = Au + e g`` has the closed
form (docs/model.md eq. E1; Duhamel's theorem applied to the discrete system)

    u(s) = g(s) 1 − P (φ(s) ⊙ a),   φ_n(s) = b (e^{−bs} − e^{−μ_n s})/(μ_n − b),

and, with the conserving quadrature, ``I(s) = g(s) − 2 Σ_n a_n² φ_n(s)`` (E2). ``φ_n`` is
evaluated as ``b s e^{−min(b, μ_n) s} (1 − e^{−|μ_n − b| s})/(|μ_n − b| s)``, which is exact,
never overflows and tends to ``b s e^{−bs}`` at ``μ_n = b``.
"""

from __future__ import annotations

from .._jax import jax, jnp
from .._params import Params
from ._operator import RadialOperator, radial_operator
from ._solution import KineticsSolution


def _expm1_ratio(y):
    """``(1 − e^{−y})/y`` for ``y ≥ 0``, smooth through ``y = 0``."""
    small = y < 1e-8
    y_safe = jnp.where(small, 1.0, y)
    return jnp.where(small, 1.0 - 0.5 * y, -jnp.expm1(-y_safe) / y_safe)


def duhamel_phi(b, s, mu):
    """``φ_n(s) = b (e^{−bs} − e^{−μ_n s})/(μ_n − b)`` for all rates ``mu`` (eq. E1).

    ``b`` and ``s`` broadcast against each other; the result has a trailing axis over ``mu``.
    """
    b = jnp.asarray(b)[..., None]
    s = jnp.asarray(s)[..., None]
    return b * s * jnp.exp(-jnp.minimum(b, mu) * s) * _expm1_ratio(jnp.abs(mu - b) * s)


def exact_index(params: Params, t_h, op: RadialOperator) -> jax.Array:
    """Global index ``I_c(t)`` of the MOL system, exactly (eq. E2). Cheapest path."""
    s = params.s(t_h)
    g = -jnp.expm1(-params.b * s)
    phi = duhamel_phi(params.b, s, op.mu)
    return g - 2.0 * jnp.sum(op.a**2 * phi, axis=-1)


def exact_field(params: Params, t_h, op: RadialOperator) -> jax.Array:
    """Nodal field ``i_c(ρ_j, t)`` (…, N + 1) of the MOL system, exactly (eq. E1)."""
    s = params.s(t_h)
    g = -jnp.expm1(-params.b * s)
    phi = duhamel_phi(params.b, s, op.mu)
    interior = g[..., None] - (phi * op.a) @ op.P.T
    return jnp.concatenate([interior, g[..., None]], axis=-1)


def solve_exact(params: Params, t_h, op: RadialOperator | None = None) -> KineticsSolution:
    """Solve the drying kinetics with the exact eigen propagator (eqs. E1–E2).

    Args:
        params: model parameters (i_T, D, t_T, R are used).
        t_h: output times (T,) in hours, ≥ 0.
        op: the MOL operator (default: :func:`radial_operator` with 64 cells).

    Returns:
        A :class:`KineticsSolution`; ``ok`` is always ``True``.

    Examples:
        >>> from cembond_jax import Params, solve_exact
        >>> sol = solve_exact(Params(i_T=0.9, D=17.0, t_T=9.0), [0.0, 9.0])
        >>> [round(float(x), 3) for x in sol.I_c]
        [0.0, 0.853]
    """
    op = radial_operator() if op is None else op
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    field = exact_field(params, t, op)
    I_c = field @ op.weights
    return KineticsSolution(
        t=t, I_c=I_c, field=field, r=op.rho * params.R, ok=jnp.asarray(True)
    )


def axis_time(params: Params, op: RadialOperator | None = None, *, iters: int = 80):
    """Time (h) at which the axis reaches ``i_T``: the start of regime 3 (eq. S6).

    Bisection on the exact axis value in log time, followed by one Newton step whose
    derivative is taken through the implicit function theorem, so the result is
    differentiable in the parameters.
    """
    op = radial_operator() if op is None else op
    b = params.b

    def axis_value(s):
        g = -jnp.expm1(-b * s)
        phi = duhamel_phi(b, s, op.mu)
        return g - jnp.sum(phi * op.a * op.P[0])

    i_T = jnp.asarray(params.i_T)
    s_lo = jnp.log(params.s(params.t_T))  # the surface reaches i_T at t_T: the axis later
    s_hi = jnp.log(params.s(params.t_T) + 40.0 / op.mu[0] + 40.0 / b)

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        above = axis_value(jnp.exp(mid)) >= i_T
        return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

    lo, hi = jax.lax.fori_loop(0, iters, body, (s_lo, s_hi))
    s_b = jax.lax.stop_gradient(jnp.exp(0.5 * (lo + hi)))
    # One Newton step: value exact at s_b, derivative right by the implicit function theorem.
    val, slope = jax.jvp(axis_value, (s_b,), (jnp.ones_like(s_b),))
    s_star = s_b - (val - i_T) / jax.lax.stop_gradient(slope)
    return s_star * params.time_scale
