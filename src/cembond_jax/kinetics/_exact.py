"""The exact propagator of the semi-discrete system: one kernel for every surface law.

For a surface law with one piece, ``g(s) = 1 − e^{−bs}``, and ``u(0) = 0``, the MOL system
``u' = Au + e g`` has the closed form (docs/model.md eq. E1; Duhamel's theorem applied to the
discrete system)

    u(s) = g(s) 1 − P (φ(s) ⊙ a),   φ_n(s) = b (e^{−bs} − e^{−μ_n s})/(μ_n − b),

and, with the conserving quadrature, ``I(s) = g(s) − 2 Σ_n a_n² φ_n(s)`` (E2). ``φ_n`` is
evaluated as ``b s e^{−min(b, μ_n) s} (1 − e^{−|μ_n − b| s})/(|μ_n − b| s)``, which is exact,
never overflows and tends to ``b s e^{−bs}`` at ``μ_n = b``.

For a law with several pieces the modes are propagated exactly from piece to piece (eq.
SC3, :func:`modal_states`). :func:`mol_field` is the one dimensionless kernel: every
exact path (``solve_exact``, ``simulate``, the calibration's forward, predict, design) ends
there.
"""

from __future__ import annotations

import equinox as eqx

from .._jax import jax, jnp, traced_floats
from .._params import Params
from ._boundary import ExponentialSurface, PaperSurface, SurfaceLaw
from ._flux import FluxSurface, solve_flux_exact
from ._operator import RadialOperator, radial_operator
from ._solution import KineticsSolution


def _expm1_ratio(y):
    """``(1 − e^{−y})/y`` for ``y ≥ 0``, smooth through ``y = 0``."""
    small = y < 1e-8
    y_safe = jnp.where(small, 1.0, y)
    return jnp.where(small, 1.0 - 0.5 * y, -jnp.expm1(-y_safe) / y_safe)


def _overlap(c, b, s, mu):
    """``c (e^{−bs} − e^{−μs})/(μ − b)``, stable; ``c`` and ``b`` already carry the mode axis."""
    return c * s * jnp.exp(-jnp.minimum(b, mu) * s) * _expm1_ratio(jnp.abs(mu - b) * s)


def duhamel_phi(b, s, mu):
    """``φ_n(s) = b (e^{−bs} − e^{−μ_n s})/(μ_n − b)`` for all rates ``mu`` (eq. E1).

    ``b`` and ``s`` broadcast against each other; the result has a trailing axis over ``mu``.
    """
    b = jnp.asarray(b)[..., None]
    return _overlap(b, b, jnp.asarray(s)[..., None], mu)


def _one_piece_field(surface: SurfaceLaw, s, op: RadialOperator) -> jax.Array:
    """Eq. E1: the nodal field (…, N + 1) for a one-piece law ``g = 1 − e^{−bs}``."""
    # The value first, then the rate, each asked of the law: for PaperSurface the gradients
    # then add up in the order they always did (the calibration's draws are bit-identical).
    g = surface(s)
    phi = duhamel_phi(surface.pieces()[1][..., 0], s, op.mu)
    interior = g[..., None] - (phi * op.a) @ op.P.T
    return jnp.concatenate([interior, g[..., None]], axis=-1)


class ModalStates(eqx.Module):
    """Modal states at the start of every piece of a surface law (eq. SC3).

    Attributes:
        s_breaks: breaks (K − 1,) and b: rates (K,) of the law, dimensionless.
        v_starts: modal states ``v(s_k)`` (K, N); B_starts: ``B(s_k)`` (K,).
    """

    s_breaks: jax.Array
    b: jax.Array
    v_starts: jax.Array
    B_starts: jax.Array

    def field(self, s, op: RadialOperator) -> jax.Array:
        """Nodal field (T, N + 1) at dimensionless times ``s`` (any order)."""
        s = jnp.atleast_1d(jnp.asarray(s, dtype=float))
        s_starts = jnp.concatenate([jnp.zeros(1), self.s_breaks])
        k = jnp.searchsorted(self.s_breaks, s, side="right")
        sig = jnp.maximum(s - s_starts[k], 0.0)
        b = self.b[k]
        c = jnp.exp(-self.B_starts[k])[:, None]
        v = _advance(self.v_starts[k], c, b[:, None], sig[:, None], op)
        g = 1.0 - c[:, 0] * jnp.exp(-b * sig)
        return jnp.concatenate([v @ op.P.T, g[:, None]], axis=-1)


def _advance(v, c, b, sig, op: RadialOperator):
    """Eq. SC3: modes after ``sig`` on a piece of rate ``b`` entered with ``1 − g = c``.

    ``v(σ) = v e^{−μσ} + a (1 − e^{−μσ}) − c μ a (e^{−bσ} − e^{−μσ})/(μ − b)`` (the MOL
    steady state is ``u = 1``, so ``P⁻¹e = μ a``).
    """
    mu, a = op.mu, op.a
    e = jnp.exp(-mu * sig)
    return v * e + a * (1.0 - e) - c * mu * a * _overlap(1.0, b, sig, mu)


def modal_states(surface: SurfaceLaw, op: RadialOperator) -> ModalStates:
    """Propagate the modes exactly through the pieces of a dimensionless law (eq. SC3)."""
    s_b, b = surface.pieces()
    mu = op.mu

    def step(carry, piece):
        v, B = carry
        b_k, ds = piece
        return (_advance(v, jnp.exp(-B), b_k, ds, op), B + b_k * ds), (v, B)

    ds = jnp.diff(jnp.concatenate([jnp.zeros(1), s_b]))
    # States at the start of every piece (the last piece's start comes out of the carry).
    (v_last, B_last), (v_starts, B_starts) = jax.lax.scan(
        step, (jnp.zeros_like(mu), jnp.zeros(())), (b[:-1], ds)
    )
    v_starts = jnp.concatenate([v_starts, v_last[None]], axis=0)  # (K, N)
    B_starts = jnp.concatenate([B_starts, B_last[None]])
    return ModalStates(s_b, b, v_starts, B_starts)


def mol_field(surface: SurfaceLaw, s, op: RadialOperator) -> jax.Array:
    """The exact kernel: nodal field (…, N + 1) of the MOL system at dimensionless times ``s``.

    Args:
        surface: the surface law in the clock ``s`` (:meth:`SurfaceLaw.rescaled`).
        s: dimensionless times (…,), ≥ 0.
        op: the MOL operator.

    One piece: eq. E1 (broadcast over ``s`` and the rate); several: eq. SC3. ``I_c`` is
    ``mol_field(...) @ op.weights`` (eq. M3).
    """
    if surface.pieces()[0].shape[-1] == 0:
        return _one_piece_field(surface, s, op)
    return modal_states(surface, op).field(s, op)


def _dimensionless(params: Params, surface: SurfaceLaw | None) -> SurfaceLaw:
    """The law in ``s = D t/R²`` (default: the paper's law, :class:`PaperSurface`)."""
    if surface is None:
        return PaperSurface(params)
    return surface.rescaled(params.time_scale)


def exact_index(params: Params, t_h, op: RadialOperator) -> jax.Array:
    """Global index ``I_c(t)`` of the MOL system, exactly (eq. E2). Cheapest path.

    For the paper's law only; other laws: ``exact_field(params, t, op, surface) @ op.weights``.
    """
    s = params.s(t_h)
    g = ExponentialSurface(params.b)(s)
    phi = duhamel_phi(params.b, s, op.mu)
    return g - 2.0 * jnp.sum(op.a**2 * phi, axis=-1)


def exact_field(params: Params, t_h, op: RadialOperator, surface=None) -> jax.Array:
    """Nodal field ``i_c(ρ_j, t)`` (…, N + 1) of the MOL system, exactly (eqs. E1, SC3).

    ``surface``: a :class:`SurfaceLaw` in hours (default the paper's law, eq. K2).
    """
    return mol_field(_dimensionless(params, surface), params.s(t_h), op)


def solve_exact(
    params: Params, t_h, op: RadialOperator | None = None, *, surface=None
) -> KineticsSolution:
    """Solve the drying kinetics with the exact eigen propagator (eqs. E1–E2, SC3).

    Args:
        params: model parameters (i_T, D, t_T, R are used).
        t_h: output times (T,) in hours, ≥ 0.
        op: the MOL operator (default: :func:`radial_operator` with 64 cells).
        surface: a :class:`SurfaceLaw` in hours (default: the paper's law with
            ``params.beta``, eq. K2), or a :class:`FluxSurface` (eqs. E3–E4).

    Returns:
        A :class:`KineticsSolution`; ``ok`` is always ``True``.

    Examples:
        >>> from cembond_jax import Params, solve_exact
        >>> sol = solve_exact(Params(i_T=0.9, D=17.0, t_T=9.0), [0.0, 9.0])
        >>> [round(float(x), 3) for x in sol.I_c]
        [0.0, 0.853]
    """
    # one compiled program per call signature (op by op, each new shape compiled every
    # primitive apart: 4.4-5.7 s against 1.3 s); the numbers traced, so new values reuse it
    params, surface = traced_floats((params, surface))
    return _solve_exact(params, jnp.atleast_1d(jnp.asarray(t_h, dtype=float)), op, surface)


@eqx.filter_jit
def _solve_exact(params, t, op, surface):
    if isinstance(surface, FluxSurface):
        return solve_flux_exact(params, t, op, surface)
    op = radial_operator() if op is None else op
    field = exact_field(params, t, op, surface)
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
        g = ExponentialSurface(b)(s)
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
