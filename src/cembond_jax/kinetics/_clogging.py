"""Pore clogging: a diffusion law that decreases as crystals fill the pores (docs/model.md
eqs. K11, M8, M9). Only diffrax solves it: the MOL system is nonlinear.

The law (eq. K11) is Archie's: the effective diffusivity of a porous medium scales as a power
of its open porosity, and the crystals fill the pores in proportion to the index, so

    D(i) = D₀ (1 − i/i_max)^m,

with ``i_max > 1`` the index at which the pores would close and ``m ≥ 0`` the cementation
exponent (``m = 0``: the constant-D model of eq. K1).

The system (eq. M8) keeps the conservative finite volumes of eq. M1 and puts the diffusivity
on the faces, at the mean of the two node values, so the Jacobian is tridiagonal and
``I = Σ w_j u_j`` still gains exactly the surface flux (eq. M3). It is integrated in hours,
so that the output times do not depend on any parameter.

Gradients (eq. M9): by default the whole field's Jacobian with respect to every leaf of the
laws is integrated with the state (forward sensitivities, one tridiagonal factorisation
shared by the state and every sensitivity), and handed to JAX through a ``custom_jvp``
whose tangent is a product with that Jacobian: JAX then needs to differentiate nothing
inside the solver, and the product is linear, so ``jax.grad``, ``jax.jvp`` and ``jacfwd``
all work.

The surface enters through a :class:`SurfaceClosure` (``n_unknowns``, ``nodes``,
``outer_flux``, ``onset_level``): :class:`DirichletClosure` imposes a :class:`SurfaceLaw`
value (eqs. K2, K3); :class:`RobinClosure` is the flux law of eqs. K8–K10 (a
:class:`~cembond_jax.kinetics.FluxSurface`, its Biot number ``hR/D₀`` from
``FluxSurface.biot``): the surface node becomes an unknown whose outer face carries the
Robin flux of eq. M6, the Jacobian stays tridiagonal, and the onset (eq. K10) is found on
the dense output by the flux law's own :func:`~cembond_jax.kinetics._flux.dense_onset`,
its tangent from the sensitivities (eq. M9).
"""

from __future__ import annotations

import abc

import diffrax
import equinox as eqx
import jax.flatten_util
import lineax as lx
import numpy as np
import optimistix as optx

from .._errors import UserError
from .._jax import jax, jnp
from .._params import _check
from ._boundary import SurfaceLaw
from ._flux import FluxSurface, _check_params, dense_onset
from ._operator import RadialOperator, radial_operator
from ._solution import KineticsSolution

_FLOOR = 1e-12  # keeps (1 − u/i_max) positive while a Newton iterate overshoots
FIRST_STEP = 1e-3
"""First step of the fixed-step grid (``mol_clogging(steps=)``), as a fraction of the span."""


class DiffusionLaw(eqx.Module):
    """The diffusion-law protocol: ``D(i)/D₀`` as a function of the bond index."""

    @abc.abstractmethod
    def relative(self, u):
        """``D(u)/D₀`` (broadcast over ``u``)."""


class ConstantDiffusion(DiffusionLaw):
    """Constant diffusivity (eq. K1): ``D(i) = D₀``; the exact path and eq. M2 solve it."""

    def relative(self, u):
        return jnp.ones_like(u)


class CloggingDiffusion(DiffusionLaw):
    """Pore clogging (eq. K11, Archie's law): ``D(i) = D₀ (1 − i/i_max)^m``.

    Attributes:
        i_max: index at which the pores would close (–), > 1 (the index never exceeds 1).
        m: cementation exponent (–), ≥ 0; 0 is the constant-D model.

    Examples:
        >>> law = CloggingDiffusion(i_max=2.0, m=1.0)
        >>> float(law.relative(1.0))
        0.5
    """

    i_max: jax.Array | float
    m: jax.Array | float

    def __check_init__(self):
        _check("i_max", self.i_max, lo=1.0)
        _check("m", self.m, lo=0.0, lo_open=False)

    def relative(self, u):
        return jnp.maximum(1.0 - u / self.i_max, _FLOOR) ** self.m


DIFFUSION_LAWS = {"constant": ConstantDiffusion, "clogging": CloggingDiffusion}


def diffusion_law(name: str, *args) -> DiffusionLaw:
    """The registered diffusion law ``name`` built from ``args``; a :class:`UserError`
    naming the choices otherwise."""
    if name not in DIFFUSION_LAWS:
        raise UserError(f"diffusion must be one of {', '.join(DIFFUSION_LAWS)}, got {name!r}")
    return DIFFUSION_LAWS[name](*args)


class SurfaceClosure(eqx.Module):
    """How the surface closes eq. M8: which nodes are unknowns and what flux enters.

    A prescribed law (:class:`DirichletClosure`) fixes the surface node; the flux law
    (:class:`RobinClosure`) makes it an unknown. Pass a closure as ``surface`` to
    :func:`mol_clogging`.
    """

    @abc.abstractmethod
    def n_unknowns(self, n: int) -> int:
        """Number of unknowns for ``n`` cells."""

    @abc.abstractmethod
    def nodes(self, t, y):
        """All node values (N + 1,) from the unknowns ``y`` at time ``t`` (h)."""

    @abc.abstractmethod
    def outer_flux(self, t, u):
        """``F_{N+1/2}`` into the surface node's half cell, or ``None`` (no equation there)."""

    def jump_times(self):
        """Times (h) where the forcing jumps, or ``None``."""
        return None

    def onset_level(self):
        """The surface value whose first time the solve returns (eq. K10), or ``None`` (the
        onset is a parameter, not an output)."""
        return None


class DirichletClosure(SurfaceClosure):
    """The surface node takes the value of a :class:`SurfaceLaw` (eqs. K2, K3)."""

    surface: SurfaceLaw

    def n_unknowns(self, n: int) -> int:
        return n

    def nodes(self, t, y):
        return jnp.concatenate([y, jnp.atleast_1d(self.surface(t))])

    def outer_flux(self, t, u):
        return None

    def jump_times(self):
        return self.surface.jump_times()


class RobinClosure(SurfaceClosure):
    """The flux (Robin) law on eq. M8 (eqs. K8–K10, M6): all ``N + 1`` nodes are unknowns,
    the outer face carries ``F_{N+1/2} = Bi (1 − u_N)``, and the onset is where ``u_N``
    reaches ``level`` (``i_T``). Build it with :meth:`of`.

    Attributes:
        biot: ``Bi = hR/D₀`` (eq. K9 at ``D = D₀``); level: ``i_T``.
    """

    biot: jax.Array | float
    level: jax.Array | float

    @classmethod
    def of(cls, params, surface: FluxSurface) -> RobinClosure:
        """The closure of ``surface`` for ``params`` (``D₀ = params.D``; no ``t_T``)."""
        _check_params(params)
        return cls(surface.biot(params), params.i_T)

    def n_unknowns(self, n: int) -> int:
        return n + 1

    def nodes(self, t, y):
        return y

    def outer_flux(self, t, u):
        return self.biot * (1.0 - u[-1])

    def onset_level(self):
        return self.level


class _Grid(eqx.Module):
    """What eq. M8 needs of the operator: face conductances ``ρ_{j+1/2}/h`` and ``V_j``."""

    c: jax.Array
    V: jax.Array

    @classmethod
    def of(cls, op: RadialOperator):
        return cls(0.5 * (op.rho[:-1] + op.rho[1:]) * op.n, 0.5 * op.weights)


def _rhs(t, y, model, grid: _Grid):
    """Eq. M8 in hours: ``V_j du_j/dt = (F_{j+1/2} − F_{j−1/2}) D₀/R²``, ``F_{−1/2} = 0``."""
    closure, diffusion, time_scale = model
    u = closure.nodes(t, y)
    F = grid.c * diffusion.relative(0.5 * (u[:-1] + u[1:])) * jnp.diff(u)
    outer = closure.outer_flux(t, u)
    F_out = F if outer is None else jnp.append(F, outer)
    F_in = jnp.concatenate([jnp.zeros(1), F_out[:-1]])
    return (F_out - F_in) / grid.V[: y.shape[0]] / time_scale


def surface_flux(t, y, model, op: RadialOperator):
    """The rate at which ``Σ w_j u_j`` over the unknowns grows (eq. M3), per unit
    dimensionless time: ``2 F_{N−1/2}`` (prescribed surface) or ``2 F_{N+1/2}`` (flux law)."""
    closure, diffusion, _ = model
    u = closure.nodes(t, y)
    outer = closure.outer_flux(t, u)
    if outer is not None:
        return 2.0 * outer
    c = _Grid.of(op).c[-1]
    return 2.0 * c * diffusion.relative(0.5 * (u[-2] + u[-1])) * (u[-1] - u[-2])


class _TridiagonalColumns(lx.AbstractLinearSolver):
    """Tridiagonal solve of the stage systems of eq. M8 (and M9) for an untagged Jacobian.

    diffrax hands the root finder the Jacobian of ``Y ↦ Y − γh f(Y)`` with ``Y`` of shape
    (n, q): the state in column 0, the sensitivities in the others. The state column's block
    is tridiagonal (three products with comb vectors recover it); every sensitivity column
    has the same block, and the coupling of the sensitivities to the state is left out, as
    a chord iteration may (it converges to the same root).
    """

    def init(self, operator, options):
        shape = operator.in_structure().shape
        n = shape[0]
        j = np.arange(n)
        cols = []
        for k in range(3):
            comb = np.zeros(shape)
            comb[:, 0] = j % 3 == k
            cols.append(operator.mv(jnp.asarray(comb))[:, 0])
        cols = jnp.stack(cols)  # cols[k, i] = Σ_{j ≡ k} T[i, j]
        diag = cols[j % 3, j]
        lower = cols[(j[1:] - 1) % 3, j[1:]]  # T[i, i − 1], i = 1..n−1
        upper = cols[(j[:-1] + 1) % 3, j[:-1]]  # T[i, i + 1], i = 0..n−2
        return diag, lower, upper

    def compute(self, state, vector, options):
        diag, lower, upper = state
        x = jax.lax.linalg.tridiagonal_solve(
            jnp.append(0.0, lower), diag, jnp.append(upper, 0.0), vector
        )
        return x, lx.RESULTS.successful, {}

    def transpose(self, state, options):
        diag, lower, upper = state
        return (diag, upper, lower), options

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self):
        return True


def default_solver(linear: str = "tridiagonal", tols: tuple[float, float] | None = None):
    """Kvaerno5 with a chord root finder and the stage solve ``linear``
    (``"tridiagonal"`` or ``"dense"``: LU); the root finder's tolerances are the step-size
    controller's, or ``tols = (rtol, atol)`` (fixed steps have no controller)."""
    if linear == "tridiagonal":
        linear_solver = _TridiagonalColumns()
    elif linear == "dense":
        linear_solver = lx.AutoLinearSolver(well_posed=None)
    else:
        raise UserError(f"linear solve must be 'tridiagonal' or 'dense', got {linear!r}")
    # optimistix's Chord, not diffrax's VeryChord: on the nonlinear system VeryChord's
    # divergence test rejects half of the steps (977 steps against 99 at N = 32, m = 2).
    if tols is None:
        root_finder = diffrax.with_stepsize_controller_tols(optx.Chord)(
            linear_solver=linear_solver)
    else:
        root_finder = optx.Chord(rtol=tols[0], atol=tols[1], linear_solver=linear_solver)
    return diffrax.Kvaerno5(root_finder=root_finder)


def geometric_steps(n: int, first: float | None = None) -> np.ndarray:
    """The fixed-step grid of ``mol_clogging(steps=n)`` as fractions of the last output
    time: ``g_k = (q^k − 1)/(q^n − 1)``, ``k = 0..n``, with ``q`` such that the first step is
    ``first`` of the span (default ``min(FIRST_STEP, 1/n)``; diffusion from a jump at the
    surface is fastest at the start); ``first = 1/n`` (or ``n = 1``) gives equal steps."""
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise UserError(f"steps must be an integer >= 1, got {n!r}")
    first = min(FIRST_STEP, 1.0 / n) if first is None else first
    if not 0.0 < first <= 1.0 / n:
        raise UserError(f"the first step must be in (0, 1/steps], got {first}")
    if n == 1 or first == 1.0 / n:
        return np.linspace(0.0, 1.0, n + 1)
    lo, hi = 1.0, 2.0
    while (hi**n - 1) / (hi - 1) < 1 / first:
        hi *= 2.0
    for _ in range(200):  # bisection on q: (q^n − 1)/(q − 1) = 1/first
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if (mid**n - 1) / (mid - 1) < 1 / first else (lo, mid)
    q = 0.5 * (lo + hi)
    g = (q ** np.arange(n + 1) - 1) / (q**n - 1)
    g[-1] = 1.0
    return g


def _floats(tree):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), tree)


def _integrate(model, t, op, sensitivities, cfg):
    """Integrate eq. M8 (with ``sensitivities``, eq. M9 too).

    Returns the nodal field (T, N + 1), the onset ``(t_T, I_T)`` (2,) of a closure with an
    ``onset_level`` (else (0,)), and, with ``sensitivities``, their Jacobians (T, N + 1, p)
    and (2 or 0, p) w.r.t. the leaves of ``model`` raveled by ``ravel_pytree`` and the
    field's rate ``du/dt`` at the output times (T, N + 1), its derivative w.r.t. those times
    (else ``None``, ``None``, ``None``).
    """
    grid = _Grid.of(op)
    theta, unravel = jax.flatten_util.ravel_pytree(model)
    p = theta.shape[0] if sensitivities else 0
    closure = model[0]
    n_y = closure.n_unknowns(op.n)
    basis = jnp.eye(p)

    def with_tangents(fn, y, th, S):
        """``fn(y, th)`` and its derivative along (S[:, k], e_k) for every parameter k."""
        if not sensitivities:
            return fn(y, th), None
        out, lin = jax.linearize(fn, y, th)
        return out, jax.vmap(lin, in_axes=(1, 0), out_axes=-1)(S, basis)

    def vector_field(t_, Y, th):
        f = lambda y, th_: _rhs(t_, y, unravel(th_), grid)  # noqa: E731
        fy = f(Y[:, 0], th)
        if not sensitivities:
            return fy[:, None]
        # The chord iteration ignores ∂(JS)/∂u anyway: cut it, so that the stage Jacobian
        # diffrax linearises needs no second derivatives (1.4× faster at N = 32).
        _, dS = with_tangents(f, jax.lax.stop_gradient(Y[:, 0]), th, Y[:, 1:])
        return jnp.concatenate([fy[:, None], dS], axis=1)

    def nodal(t_, Y):
        return with_tangents(lambda y, th_: unravel(th_)[0].nodes(t_, y), Y[:, 0], theta,
                             Y[:, 1:])

    level = closure.onset_level()
    t1 = t[-1]
    if cfg.steps is None:
        controller = diffrax.PIDController(rtol=cfg.rtol, atol=cfg.atol, norm=cfg.norm)
        jumps = closure.jump_times()
        if jumps is not None:
            controller = diffrax.ClipStepSizeController(controller, jump_ts=jumps)
        dt0 = jnp.clip(0.1 * t1, 1e-12, 1e-4 * model[2])
    else:  # fixed steps: no error control (mol_clogging refuses a surface with jumps)
        controller, dt0 = diffrax.StepTo(t1 * jnp.asarray(cfg.steps)), None
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        cfg.solver,
        t0=0.0,
        t1=t1,
        dt0=dt0,
        y0=jnp.zeros((n_y, 1 + p)),
        args=theta,
        saveat=diffrax.SaveAt(ts=t, dense=level is not None),
        stepsize_controller=controller,
        adjoint=cfg.adjoint,
        max_steps=cfg.max_steps,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    u, J = jax.vmap(nodal)(t, sol.ys)
    onset, J_onset = jnp.zeros(0), (None if J is None else jnp.zeros((0, p)))
    if level is not None:
        def state(t_):
            return closure.nodes(t_, sol.evaluate(t_)[:, 0])

        onset, J_onset = _onset(state, lambda t_: nodal(t_, sol.evaluate(t_)), level, t1, op,
                                cfg.onset_iters, theta, unravel, sensitivities)
    rate = None
    if sensitivities:  # d u(t_k)/d t_k: the nodes' time derivative along eq. M8
        def node_rate(t_, Y):
            y = Y[:, 0]
            return jax.jvp(lambda tt, yy: closure.nodes(tt, yy), (t_, y),
                           (jnp.ones_like(t_), _rhs(t_, y, model, grid)))[1]

        rate = jax.vmap(node_rate)(t, sol.ys)
    nan = lambda x: None if x is None else jnp.where(ok, x, jnp.nan)  # noqa: E731
    return nan(u), nan(onset), nan(J), nan(J_onset), nan(rate)


def _onset(state, nodal, level, t1, op, iters, theta, unravel, sensitivities):
    """Eq. K10 on the dense output (``state(t)``: the nodes; ``nodal(t)``: the nodes and
    their Jacobian ``S``): ``(t_T, I_T)`` and, with ``sensitivities``, their Jacobian
    (2, p) by the implicit function theorem (eq. M9)."""
    t_T = dense_onset(lambda t_: state(t_)[-1], level, t1, iters)
    if not sensitivities:
        return jnp.stack([t_T, op.weights @ state(t_T)]), None
    (u_T, S_T), (du_T, _) = jax.jvp(nodal, (t_T,), (jnp.ones_like(t_T),))
    reached = state(t1)[-1] >= level  # as in dense_onset: else t_T = t1, fixed
    d_level = jax.grad(lambda th: unravel(th)[0].onset_level())(theta)
    dt_T = jnp.where(reached, (d_level - S_T[-1]) / du_T[-1], 0.0)
    dI_T = op.weights @ (S_T + du_T[:, None] * dt_T[None, :])
    return jnp.stack([t_T, op.weights @ u_T]), jnp.stack([dt_T, dI_T])


def _state_norm(Y):
    """RMS of the state column only: the sensitivities ride on the state's steps."""
    return jnp.sqrt(jnp.mean(Y[:, 0] ** 2))


class _Config(eqx.Module):
    rtol: float
    atol: float
    max_steps: int
    onset_iters: int
    solver: diffrax.AbstractSolver
    adjoint: diffrax.AbstractAdjoint
    norm: object
    steps: tuple[float, ...] | None = eqx.field(static=True, default=None)  # grid fractions


_ADJOINTS = {"sensitivity": diffrax.ForwardMode, "forward": diffrax.ForwardMode,
             "reverse": diffrax.RecursiveCheckpointAdjoint}


def mol_clogging(
    surface: SurfaceLaw | SurfaceClosure,
    t_h,
    time_scale,
    diffusion: DiffusionLaw,
    op: RadialOperator | None = None,
    *,
    rtol: float = 1e-7,
    atol: float = 1e-10,
    max_steps: int = 16384,
    gradient: str = "sensitivity",
    linear: str = "tridiagonal",
    error_on: str = "state",
    solver=None,
    onset_iters: int = 60,
    steps: int | None = None,
) -> KineticsSolution:
    """Integrate the nonlinear MOL system of a diffusion law (eq. M8) with diffrax.

    Args:
        surface: a prescribed surface law (a :class:`SurfaceLaw` called with hours, imposed
            as the surface value), or a :class:`SurfaceClosure`: ``RobinClosure.of(params,
            FluxSurface(h))`` for the flux law (``solve_diffrax`` builds it).
        t_h: output times (T,) in hours, ascending, ≥ 0.
        time_scale: ``R²/D₀`` in hours.
        diffusion: the law ``D(i)/D₀`` (:class:`CloggingDiffusion`, eq. K11).
        op: the MOL operator (default 64 cells); only its grid is used.
        rtol, atol: tolerances of the PID step-size controller.
        max_steps: step budget; exceeding it marks the solution as failed.
        gradient: ``"sensitivity"`` (forward sensitivities integrated with the state, eq.
            M9, behind a ``custom_jvp``: the fast default), ``"forward"`` (diffrax
            ``ForwardMode``) or ``"reverse"`` (``RecursiveCheckpointAdjoint``): how JAX
            differentiates the solve.
        linear: stage solve, ``"tridiagonal"`` (O(N)) or ``"dense"`` (LU).
        error_on: ``"state"`` (step control on the state only) or ``"all"`` (on the
            sensitivities too); ``"sensitivity"`` gradients only.
        solver: a diffrax solver (default Kvaerno5 with the ``linear`` stage solve).
        onset_iters: bisection steps on the dense output for the flux law's onset.
        steps: ``None`` (default): adaptive steps (PID controller, ``rtol``, ``atol``); an
            integer: that many fixed steps on the geometric grid :func:`geometric_steps`
            (first step ``min(FIRST_STEP, 1/steps)`` of the span) from 0 to the last output
            time, no error control: ``rtol``, ``atol`` then only bound the stage iterations
            of the chord root finder, in its own max norm over the state and the
            sensitivities (``error_on`` does not apply). A ``solver`` given with fixed
            steps needs a root finder with its own tolerances
            (``default_solver(tols=(rtol, atol))``). A measured option of
            ``benchmarks/bench_diffrax.py``: its accuracy is the user's to check.

    Returns:
        A :class:`KineticsSolution` with dimensionless radii ``r = ρ``; under the flux law
        with ``t_onset`` (h) and ``I_onset`` (eq. K10; the last output time and the index
        there when the surface has not reached ``i_T`` by then). ``ok`` is ``False`` and
        the outputs NaN when the solve failed.
    """
    op = radial_operator() if op is None else op
    if gradient not in _ADJOINTS:
        raise UserError(f"gradient must be one of {', '.join(_ADJOINTS)}, got {gradient!r}")
    if error_on not in ("state", "all"):
        raise UserError(f"error_on must be 'state' or 'all', got {error_on!r}")
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    closure = surface if isinstance(surface, SurfaceClosure) else DirichletClosure(surface)
    fractions = None if steps is None else tuple(geometric_steps(steps).tolist())
    if steps is not None and closure.jump_times() is not None:
        raise UserError("fixed steps need a surface without jumps (a schedule's pieces "
                        "jump): leave steps=None")
    if solver is None:
        solver = default_solver(linear, None if steps is None else (rtol, atol))
    cfg = _Config(rtol, atol, max_steps, onset_iters, solver, _ADJOINTS[gradient](),
                  _state_norm if error_on == "state" else optx.rms_norm, fractions)
    model = _floats((closure, diffusion, time_scale))

    if gradient == "sensitivity":

        # the output times are an input too (the calibration's clock nodes move them, eq.
        # L1): their tangent is the field's rate there; the onset's is left at zero (it
        # moves with the last output time only when the surface has not reached i_T)
        @jax.custom_jvp
        def solve(model, t):
            return _integrate(model, t, op, False, cfg)[:2]

        @solve.defjvp
        def _solve_jvp(primals, tangents):
            field, onset, J, J_onset, rate = _integrate(*primals, op, True, cfg)
            d_theta = jax.flatten_util.ravel_pytree(tangents[0])[0]
            return (field, onset), (J @ d_theta + rate * tangents[1][:, None],
                                    J_onset @ d_theta)

        field, onset = solve(model, t)
    else:
        field, onset = _integrate(model, t, op, False, cfg)[:2]
    ok = jnp.all(jnp.isfinite(field))
    has_onset = closure.onset_level() is not None
    return KineticsSolution(t=t, I_c=field @ op.weights, field=field, r=op.rho, ok=ok,
                            t_onset=onset[0] if has_onset else None,
                            I_onset=onset[1] if has_onset else None)
