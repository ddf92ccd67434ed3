"""Piecewise-constant drying schedules RH(t), T(t) solved with diffrax (docs/design.md §3).

On piece ``k`` (``t_{k−1} ≤ t < t_k``) the conditions give a surface rate ``β_k`` and a
diffusion coefficient ``D_k`` (eqs. D6–D7). Because ``D`` changes with ``T``, the kinetics are
solved in the *diffusion clock* ``τ(t) = ∫₀ᵗ D(t')/R² dt'`` (eq. SC1): in ``τ`` the MOL system
is the parameter-free ``du/dτ = A u + e g``, and the surface history is again first order with
piecewise-constant rates ``b_k = β_k R²/D_k`` and breaks ``τ(t_k)`` (eq. SC2). That is the
kinetics layer's :class:`PiecewiseRateSurface`, integrated by :func:`mol_diffrax` (which
steps exactly to the breaks). With one piece, ``τ = D t/R²`` and ``b = βR²/D``: the
constant-condition solution, which the exact propagator computes too.

Under the flux law (K8) the surface is not prescribed: each piece has a Biot number
``Bi_k = h_k R/D_k`` in the same clock (eq. SC4, ``h_k`` by eq. D9), and the exact path
propagates the Robin modes of each piece (eq. E5).
"""

from __future__ import annotations

import equinox as eqx

from .._errors import UserError
from .._jax import jax, jnp
from .._params import Params
from ..kinetics import (
    KineticsSolution,
    ModalStates,
    PiecewiseRateSurface,
    RobinStates,
    modal_states,
    mol_diffrax,
    radial_operator,
    robin_states,
)
from ..physics import DryingMap, check_drying


class Schedule(eqx.Module):
    """Piecewise-constant drying conditions.

    Attributes:
        t_breaks: interior break times (K − 1,), ascending (h).
        T_C: temperature on each piece (K,) (°C).
        RH: relative humidity on each piece (K,) (fraction).
        flow: air-flow factor (scalar).
    """

    t_breaks: jax.Array
    T_C: jax.Array
    RH: jax.Array
    flow: jax.Array | float = 1.0

    def __init__(self, t_breaks, T_C, RH, flow=1.0):
        self.t_breaks = jnp.atleast_1d(jnp.asarray(t_breaks, dtype=float))
        K = self.t_breaks.shape[0] + 1
        self.T_C = jnp.broadcast_to(jnp.asarray(T_C, dtype=float), (K,))
        self.RH = jnp.broadcast_to(jnp.asarray(RH, dtype=float), (K,))
        self.flow = flow
        check_drying(self.T_C, self.RH, flow)

    @classmethod
    def equal_steps(cls, horizon_h, T_C, RH, flow=1.0) -> Schedule:
        """``K = len(RH)`` (or ``len(T_C)``) equal steps over ``[0, horizon_h]``; the last
        one is held after the horizon."""
        T = jnp.atleast_1d(jnp.asarray(T_C, dtype=float))
        H = jnp.atleast_1d(jnp.asarray(RH, dtype=float))
        K = max(T.shape[0], H.shape[0])
        if K < 1:
            raise UserError("a schedule needs at least one step")
        breaks = jnp.asarray(horizon_h, dtype=float) * jnp.arange(1, K) / K
        return cls(breaks, T, H, flow)


def schedule_clock(params: Params, schedule: Schedule, dmap: DryingMap, R=None):
    """Diffusion clock and surface of a schedule (eqs. SC1–SC2).

    Returns:
        ``(clock, surface)``: ``clock`` is a :class:`PiecewiseRateSurface` whose
        ``cumulative_rate(t)`` is ``τ(t)``; ``surface`` is the surface history in ``τ``.
    """
    R = params.R if R is None else R
    f_beta = dmap.rate_factor(schedule.T_C, schedule.RH, schedule.flow)
    beta = params.beta * f_beta
    clock, c = _diffusion_clock(params, schedule, dmap, R)
    tau_breaks = clock.cumulative_rate(schedule.t_breaks)
    return clock, PiecewiseRateSurface(tau_breaks, beta / c)


def _diffusion_clock(params: Params, schedule: Schedule, dmap: DryingMap, R):
    """``τ(t)`` of eq. SC1 and its rate ``dτ/dt = D_k/R²`` on each piece (1/h)."""
    f_D = dmap.diffusion_factor(schedule.T_C, schedule.RH, schedule.flow)
    c = params.D * f_D / jnp.asarray(R) ** 2
    return PiecewiseRateSurface(schedule.t_breaks, c), c


def flux_schedule_clock(params: Params, h, schedule: Schedule, dmap: DryingMap, R=None):
    """Diffusion clock and Biot numbers of a schedule under the flux law (eq. SC4).

    On piece ``k`` the map gives ``h_k`` (eq. D9) and ``D_k`` (eq. D7); in the clock ``τ``
    of eq. SC1 the flux law (K8) reads ``∂u/∂ρ = Bi_k (1 − u)`` with ``Bi_k = h_k R/D_k``
    (the diffusion coefficient is uniform in the sample, so the clock removes it from the
    interior and leaves the ratio at the surface).

    Args:
        params: ``i_T``, ``D``, ``R`` at the reference conditions of ``dmap`` (no ``t_T``).
        h: the flux law's ``h`` (mm/h) at the same reference conditions.

    Returns:
        ``(clock, biots, tau_breaks)``: the clock (``cumulative_rate(t) = τ(t)``), ``Bi_k``
        (K,) and the breaks in ``τ`` (K − 1,).
    """
    R = params.R if R is None else R
    clock, c = _diffusion_clock(params, schedule, dmap, R)
    h_k = dmap.transfer_coefficient(h, schedule.T_C, schedule.RH, schedule.flow)
    biots = h_k / (c * jnp.asarray(R))  # h_k R/D_k with D_k = c_k R²
    return clock, biots, clock.cumulative_rate(schedule.t_breaks)


def solve_schedule(
    params: Params,
    schedule: Schedule,
    t_h,
    *,
    dmap: DryingMap | None = None,
    R=None,
    op=None,
    **diffrax_options,
) -> KineticsSolution:
    """Kinetics under a drying schedule, integrated by diffrax (eqs. SC1–SC2).

    Args:
        params: parameters calibrated at the reference conditions of ``dmap``.
        schedule: the piecewise-constant conditions.
        t_h: output times (T,) in hours, ascending, > 0.
        dmap: the conditions → kinetics mapping (default :class:`DryingMap`).
        R: sample radius (mm); default ``params.R``.
        op: MOL operator (default 64 cells).
        **diffrax_options: passed to :func:`mol_diffrax` (``rtol``, ``atol``, ``adjoint``…).
    """
    dmap = DryingMap() if dmap is None else dmap
    op = radial_operator() if op is None else op
    R = params.R if R is None else R
    clock, surface = schedule_clock(params, schedule, dmap, R)
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    # The diffusion clock τ is already dimensionless: time scale 1.
    sol = mol_diffrax(surface, clock.cumulative_rate(t), 1.0, op, **diffrax_options)
    return KineticsSolution(t=t, I_c=sol.I_c, field=sol.field, r=op.rho * R, ok=sol.ok)


class PiecewiseStates(eqx.Module):
    """A schedule's diffusion clock and the modal states of its pieces (eq. SC3).

    Attributes:
        clock: the diffusion clock ``τ(t)`` (a :class:`PiecewiseRateSurface` of ``D_k/R²``).
        states: the kinetics layer's :class:`ModalStates` of the surface law in ``τ``
            (eq. SC3), or under the flux law its :class:`RobinStates` (eqs. SC4, E5).
    """

    clock: PiecewiseRateSurface
    states: ModalStates | RobinStates

    def field(self, t_h, op) -> jax.Array:
        """Nodal field (T, N + 1) at times ``t_h`` (h), any order."""
        tau = self.clock.cumulative_rate(jnp.atleast_1d(jnp.asarray(t_h, dtype=float)))
        return self.states.field(tau, op)


def piecewise_states(
    params: Params, schedule: Schedule, dmap: DryingMap, R, op, h=None
) -> PiecewiseStates:
    """Propagate the modes exactly from piece to piece (eq. SC3, :func:`modal_states`).

    With ``h`` (mm/h at the reference conditions) the flux law instead: a Biot number per
    piece (eq. SC4) and the modes of eq. M7 per piece, the state carried across the breaks
    (eq. E5, :func:`robin_states`). One piece is the constant-condition solution.

    See :func:`solve_schedule_exact`; ``.field(t, op)`` evaluates the result at any time.
    """
    if h is not None:
        clock, biots, tau_breaks = flux_schedule_clock(params, h, schedule, dmap, R)
        return PiecewiseStates(clock, robin_states(biots, tau_breaks, op))
    clock, surface = schedule_clock(params, schedule, dmap, R)
    return PiecewiseStates(clock, modal_states(surface, op))


def solve_schedule_exact(
    params: Params, schedule: Schedule, t_h, *, dmap: DryingMap | None = None, R=None, op=None,
    h=None,
) -> KineticsSolution:
    """Kinetics under a drying schedule by the exact piecewise eigen propagator (eq. SC3).

    In the modes ``v = P⁻¹u`` of the MOL operator, on a piece that starts at clock ``τ_k``
    with surface ``g = 1 − c_k e^{−b_k σ}`` (``σ = τ − τ_k``, ``c_k = e^{−B(τ_k)}``):

        ``v(σ) = v(τ_k) e^{−μσ} + a (1 − e^{−μσ}) − c_k μ a (e^{−b_k σ} − e^{−μσ})/(μ − b_k)``,

    exact for the semi-discrete system (the MOL steady state is ``u = 1``, so ``P⁻¹e = μ a``).
    Same arguments as :func:`solve_schedule`; ``h``: the flux law (eqs. SC4, E5) with this
    reference mass-transfer coefficient (mm/h), ``params`` without ``t_T``.
    """
    dmap = DryingMap() if dmap is None else dmap
    op = radial_operator() if op is None else op
    R = params.R if R is None else R
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    field = piecewise_states(params, schedule, dmap, R, op, h).field(t, op)
    return KineticsSolution(
        t=t, I_c=field @ op.weights, field=field, r=op.rho * R, ok=jnp.asarray(True)
    )
