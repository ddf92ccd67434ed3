"""The flux (Robin) surface law: its MOL system and exact propagator (docs/model.md §2–§4).

The surface exchanges with the drying air instead of following a prescribed history:

    D ∂i/∂r (R, t) = h (1 − i(R, t)),   Bi = hR/D,   ∂u/∂ρ = Bi (1 − u) at ρ = 1   (K8, K9)

so the surface value ``g(s) = u(1, s)`` is an output of the solve, and the onset time ``t_T``
(the surface reaches ``i_T``) follows from the model (eq. K10).

In the finite volumes of eq. M1 the surface node becomes an unknown whose outer face carries
the Robin flux (eq. M6), ``V_N du_N/ds = Bi (1 − u_N) − F_{N−1/2}``, so that
``dI/ds = 2 Bi (1 − u_N)`` holds exactly for ``I = Σ w_j u_j`` (eq. M3). The system
``M du/ds = K_Bi u + Bi e_N`` has a constant input and the steady state ``u = 1``; through
the symmetric ``M^{−1/2} K_Bi M^{−1/2} = Q diag(−μ) Qᵀ`` (eq. M7, an ``eigh`` per value of
``Bi``, differentiable because the eigenvalues of this Jacobi matrix are simple)

    u(s) = 1 − P (e^{−μ s} ⊙ a),   I(s) = 1 − 2 Σ_n a_n² e^{−μ_n s},          (E3, E4)

with ``P = M^{−1/2} Q`` and ``a = Qᵀ M^{1/2} 1``.
"""

from __future__ import annotations

import equinox as eqx

from .._errors import UserError
from .._jax import jax, jnp
from .._params import Params, _check
from ._operator import RadialOperator, radial_operator
from ._solution import KineticsSolution


class FluxSurface(eqx.Module):
    """The flux (Robin) surface law ``D ∂i/∂r = h (1 − i)`` at ``r = R`` (eqs. K8–K9).

    Unlike a :class:`SurfaceLaw` it prescribes no history: the surface value and the onset
    time are outputs of the solve. Pass it as ``surface=`` to ``simulate``,
    ``solve_exact`` or ``solve_diffrax``; the parameters then need no ``t_T``.

    Attributes:
        h: mass-transfer coefficient (mm/h), > 0; traced, so it can be calibrated.

    Examples:
        >>> from cembond_jax import Params, simulate
        >>> from cembond_jax.kinetics import FluxSurface
        >>> sim = simulate(Params(i_T=0.9, D=17.0), [9.0], surface=FluxSurface(h=2.0))
        >>> round(float(sim.I_c[0]), 3)
        0.875
    """

    h: jax.Array | float

    def __check_init__(self):
        _check("h", self.h, lo=0.0, unit="mm/h")

    def biot(self, params: Params) -> jax.Array:
        """Biot number ``Bi = hR/D`` (eq. K9), dimensionless."""
        return self.h * jnp.asarray(params.R) / params.D


class RobinModes(eqx.Module):
    """Eigenbasis of the Robin MOL system for one Biot number (eq. M7), and its solution.

    Attributes:
        mu: decay rates (N + 1,), ascending; P: eigenvectors ``M^{−1/2}Q`` (N + 1, N + 1);
        a: ``P⁻¹ 1 = Qᵀ M^{1/2} 1`` (N + 1,).
    """

    mu: jax.Array
    P: jax.Array
    a: jax.Array

    def field(self, s) -> jax.Array:
        """Exact nodal field (…, N + 1) at dimensionless times ``s`` (eq. E3)."""
        return 1.0 - (jnp.exp(-jnp.asarray(s)[..., None] * self.mu) * self.a) @ self.P.T

    def index(self, s) -> jax.Array:
        """Exact ``I(s) = 1 − 2 Σ a_n² e^{−μ_n s}`` (eq. E4)."""
        return 1.0 - 2.0 * jnp.sum(self.a**2 * jnp.exp(-jnp.asarray(s)[..., None] * self.mu),
                                   axis=-1)

    def onset(self, level, *, iters: int = 100):
        """Onset ``s_T`` with ``u_N(s_T) = level``, and ``I(s_T)`` (eqs. K10, E4).

        The surface value rises monotonically from 0 to 1 (the system is cooperative and its
        velocity starts non-negative). Bisection in log time, then one Newton step whose
        derivative is taken through the implicit function theorem: ``s_T`` is
        differentiable.
        """
        level = jnp.asarray(level)
        c = self.P[-1] * self.a  # 1 − u_N(s) = Σ c_n e^{−μ_n s}

        def surface(s):
            return 1.0 - jnp.sum(c * jnp.exp(-self.mu * s))

        # 1 − u_N ≤ Σ|c_n| e^{−μ_0 s}: past s_hi the surface is above the level.
        c_abs = jax.lax.stop_gradient(jnp.sum(jnp.abs(c)))
        s_hi = jnp.maximum(jnp.log(c_abs / (1.0 - level)), 1e-3) / self.mu[0]
        lohi = (jnp.log(1e-16 * s_hi), jnp.log(s_hi))

        def body(_, lohi):
            lo, hi = lohi
            mid = 0.5 * (lo + hi)
            above = surface(jnp.exp(mid)) >= level
            return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

        lo, hi = jax.lax.stop_gradient(jax.lax.fori_loop(0, iters, body, lohi))
        s_b = jnp.exp(0.5 * (lo + hi))
        val, slope = jax.jvp(surface, (s_b,), (jnp.ones_like(s_b),))
        s_T = s_b - (val - level) / jax.lax.stop_gradient(slope)
        return s_T, self.index(s_T)


def robin_matrix(biot, op: RadialOperator) -> jax.Array:
    """``K_Bi`` of eq. M6 on the ``N + 1`` nodes: conductances ``ρ_{j+1/2}/h = j + 1/2``,
    the Robin term ``−Bi`` on the surface node; symmetric, negative definite for Bi > 0."""
    c = jnp.arange(op.n) + 0.5
    diag = -jnp.concatenate([jnp.zeros(1), c]) - jnp.concatenate([c, jnp.zeros(1)])
    diag = diag.at[-1].add(-biot)
    return jnp.diag(diag) + jnp.diag(c, 1) + jnp.diag(c, -1)


def robin_modes(biot, op: RadialOperator) -> RobinModes:
    """Eigendecomposition of the Robin system (eq. M7), differentiable in ``biot`` (scalar;
    ``vmap`` for several)."""
    sq = jnp.sqrt(0.5 * op.weights)  # M^{1/2}, M = diag(V_j) = diag(w_j/2)
    sym = robin_matrix(biot, op) / sq[:, None] / sq[None, :]
    lam, Q = jnp.linalg.eigh(sym)
    Q = Q[:, ::-1]  # least negative first -> ascending decay rates
    return RobinModes(mu=-lam[::-1], P=Q / sq[:, None], a=Q.T @ sq)


def robin_field(biot, s, op: RadialOperator) -> jax.Array:
    """Exact nodal field (…, N + 1) of the Robin MOL system at times ``s`` (eq. E3)."""
    return robin_modes(biot, op).field(s)


class RobinStates(eqx.Module):
    """The Robin MOL system under a piecewise-constant Biot number (eq. E5).

    On piece ``k`` (``s_k ≤ s < s_{k+1}``, ``s_0 = 0``) the Biot number is ``Bi_k``, the
    modes those of eq. M7 at ``Bi_k`` and ``1 − u(s) = P_k (e^{−μ_k (s − s_k)} ⊙ c_k)``.

    Attributes:
        s_breaks: interior breaks (K − 1,), ascending, dimensionless.
        modes: the :class:`RobinModes` of every piece, stacked (leading axis K).
        c_starts: modal coefficients of ``1 − u`` entering each piece, in that piece's
            basis (K, N + 1); ``c_0 = a_0`` (``u = 0`` at ``s = 0``).
    """

    s_breaks: jax.Array
    modes: RobinModes
    c_starts: jax.Array

    def field(self, s, op: RadialOperator | None = None) -> jax.Array:
        """Nodal field (T, N + 1) at dimensionless times ``s`` (any order). ``op`` is not
        needed (the modes carry the basis); accepted for the interface of
        :class:`~cembond_jax.kinetics.ModalStates`."""
        s = jnp.atleast_1d(jnp.asarray(s, dtype=float))
        s_starts = jnp.concatenate([jnp.zeros(1), self.s_breaks])
        k = jnp.searchsorted(self.s_breaks, s, side="right")  # (T,)
        # Every piece at every time (σ ≥ 0, so nothing overflows), then each time's own
        # piece: K matrix products instead of a gathered (T, N + 1, N + 1) basis.
        sig = jnp.maximum(s[None, :] - s_starts[:, None], 0.0)  # (K, T)
        e = jnp.exp(-sig[..., None] * self.modes.mu[:, None, :]) * self.c_starts[:, None, :]
        w = jnp.einsum("kij,ktj->kti", self.modes.P, e)  # (K, T, N + 1)
        return 1.0 - jnp.take_along_axis(w, k[None, :, None], axis=0)[0]


def robin_states(biots, s_breaks, op: RadialOperator) -> RobinStates:
    """Eq. E5: the modes of every piece (one ``eigh`` each, eq. M7) and the state carried
    across each break in the nodal basis, ``c_{k+1} = P_{k+1}ᵀ M P_k (e^{−μ_k Δs_k} ⊙ c_k)``
    (``P⁻¹ = PᵀM``): exact for the semi-discrete system M6, whose input ``Bi e_N`` and
    steady state ``u = 1`` make ``1 − u`` obey ``M dw/ds = K_Bi w`` on every piece.

    Args:
        biots: ``Bi_k`` on the K pieces (K,), > 0.
        s_breaks: interior breaks (K − 1,), ascending, dimensionless.
        op: the MOL operator.
    """
    biots = jnp.atleast_1d(jnp.asarray(biots, dtype=float))
    s_breaks = jnp.atleast_1d(jnp.asarray(s_breaks, dtype=float))
    modes = jax.vmap(lambda b: robin_modes(b, op))(biots)
    V = 0.5 * op.weights  # M = diag(V_j)
    ds = jnp.diff(jnp.concatenate([jnp.zeros(1), s_breaks]))

    def step(c, piece):
        P, mu, P_next, d = piece
        w = P @ (jnp.exp(-mu * d) * c)  # 1 − u at the break, nodal
        c_next = P_next.T @ (V * w)
        return c_next, c_next

    _, c_next = jax.lax.scan(step, modes.a[0], (modes.P[:-1], modes.mu[:-1], modes.P[1:], ds))
    return RobinStates(s_breaks, modes, jnp.concatenate([modes.a[:1], c_next], axis=0))


def dense_onset(surface, level, s1, iters: int = 60):
    """Eq. K10 on a solver's dense output: ``surface(s_T) = level``, clipped to ``[0, s1]``.

    ``surface(s)`` is the interpolated surface value ``u_N`` (any time unit: ``s_T`` comes
    in the unit of ``s1``); it starts below ``level``. Bisection, then one Newton step whose
    derivative is taken through the implicit function theorem, so ``s_T`` is
    differentiable; ``s1`` (and a zero derivative) when the surface has not reached
    ``level`` by ``s1``. The diffrax paths of the flux law (``solve_flux_diffrax``, and
    ``mol_clogging`` with a :class:`FluxSurface`) both use it.
    """

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        above = surface(mid) >= level
        return jnp.where(above, lo, mid), jnp.where(above, mid, hi)

    lo, hi = jax.lax.stop_gradient(
        jax.lax.fori_loop(0, iters, body, (jnp.zeros_like(s1), s1))
    )
    s_b = 0.5 * (lo + hi)
    reached = jax.lax.stop_gradient(surface(s1) >= level)
    val, slope = jax.jvp(surface, (s_b,), (jnp.ones_like(s_b),))
    safe = jnp.where(reached, jax.lax.stop_gradient(slope), 1.0)
    return jnp.where(reached, s_b - (val - level) / safe, s1)


def _check_params(params: Params) -> None:
    if params.t_T is not None:
        raise UserError(
            "the flux surface law has no t_T: the onset time follows from the model "
            "(when the surface reaches i_T); build Params without t_T"
        )


def solve_flux_exact(
    params: Params, t_h, op: RadialOperator | None, surface: FluxSurface
) -> KineticsSolution:
    """The flux law by the exact eigen propagator (eqs. E3–E4, K10); scalar parameters.

    ``solve_exact(params, t_h, op, surface=FluxSurface(h))`` comes here. The onset time
    ``t_onset`` (h) and index ``I_onset = I_c(t_T)`` are part of the solution.
    """
    _check_params(params)
    op = radial_operator() if op is None else op
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    modes = robin_modes(surface.biot(params), op)
    field = modes.field(params.s(t))
    s_T, I_T = modes.onset(params.i_T)
    return KineticsSolution(
        t=t, I_c=field @ op.weights, field=field, r=op.rho * params.R, ok=jnp.asarray(True),
        t_onset=s_T * params.time_scale, I_onset=I_T,
    )
