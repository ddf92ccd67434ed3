"""The MOL system integrated with diffrax (docs/model.md eq. M2), any surface history.

The ODE is solved in dimensionless time ``s = Dt/R²``: ``du/ds = A u + e g(s R²/D)``. The
operator is parameter-free; the parameters (``R²/D`` and the surface history) travel in
``args``, so the compiled solve is reused for every parameter value.

Two bases for the same system (eq. M5):

* ``"nodal"`` integrates the nodal values ``u`` with the dense operator ``A``: the implicit
  stages factorise an N×N Jacobian. It shares nothing with the eigen propagator, which
  makes it the independent reference.
* ``"modal"`` (default) integrates the modal amplitudes ``c = P⁻¹u``:
  ``dc/ds = −μ ⊙ c + P⁻¹e g``. The Jacobian is diagonal, so every implicit stage is an O(N)
  division instead of an LU factorisation; the field is ``u = P c``. Same system, same
  solver and error control, several times cheaper per step.
"""

from __future__ import annotations

import diffrax
import jax.tree_util as jtu
import lineax as lx

from .._errors import UserError
from .._jax import jnp
from .._params import Params
from ._boundary import ExponentialSurface, SurfaceLaw
from ._clogging import ConstantDiffusion, DiffusionLaw, RobinClosure, mol_clogging
from ._operator import RadialOperator, radial_operator
from ._solution import KineticsSolution


def _vector_field(s, u, args):
    A, e, surface, time_scale = args
    return A @ u + e * surface(s * time_scale)


def _modal_field(s, c, args):
    mu, q, surface, time_scale = args
    return -mu * c + q * surface(s * time_scale)


_TERM = diffrax.ODETerm(_vector_field)
_MODAL_TERM = diffrax.ODETerm(_modal_field)


class _KnownDiagonal(lx.Diagonal):
    """Diagonal linear solve for an operator known (not tagged) to be diagonal.

    diffrax hands the root finder an untagged Jacobian; in the modal basis it is diagonal by
    construction, so one matrix-vector product with ones recovers it exactly.
    """

    def init(self, operator, options):
        ones = jtu.tree_map(lambda x: jnp.ones(x.shape, x.dtype), operator.in_structure())
        return super().init(lx.DiagonalLinearOperator(operator.mv(ones)), options)


def _modal_solver():
    root_finder = diffrax.with_stepsize_controller_tols(diffrax.VeryChord)(
        linear_solver=_KnownDiagonal()
    )
    return diffrax.Kvaerno5(root_finder=root_finder)


def solve_diffrax(
    params: Params,
    t_h,
    op: RadialOperator | None = None,
    *,
    surface: SurfaceLaw | None = None,
    diffusion: DiffusionLaw | None = None,
    **options,
) -> KineticsSolution:
    """Integrate the MOL kinetics with an implicit adaptive solver (Kvaerno5 + PID).

    ``params`` give the time scale ``R²/D`` (``R²/D₀`` for a diffusion law) and the default
    surface law (the paper's, :class:`ExponentialSurface` with ``params.beta``).

    * constant ``D`` (``diffusion`` ``None`` or :class:`ConstantDiffusion`): a prescribed
      surface by :func:`mol_diffrax` (eq. M2), a :class:`FluxSurface` by
      ``solve_flux_diffrax`` (eq. M6);
    * any other :class:`DiffusionLaw` (pore clogging, eq. K11): the nonlinear system M8 by
      :func:`mol_clogging`, with either surface law (a :class:`FluxSurface` closed by
      ``RobinClosure``).

    ``options`` are those of the function that does the work. Under the flux law the
    solution carries ``t_onset`` and ``I_onset`` (eq. K10).
    """
    from ._flux import FluxSurface

    constant = diffusion is None or isinstance(diffusion, ConstantDiffusion)
    if isinstance(surface, FluxSurface) and constant:  # the Robin system: its own vector field
        from ._flux_diffrax import solve_flux_diffrax

        return solve_flux_diffrax(params, t_h, op, surface, **options)
    if isinstance(surface, FluxSurface):
        surface = RobinClosure.of(params, surface)
    elif surface is None:
        surface = ExponentialSurface(params.beta)
    if constant:
        sol = mol_diffrax(surface, t_h, params.time_scale, op, **options)
    else:
        sol = mol_clogging(surface, t_h, params.time_scale, diffusion, op, **options)
    return KineticsSolution(t=sol.t, I_c=sol.I_c, field=sol.field, r=sol.r * params.R, ok=sol.ok,
                            t_onset=sol.t_onset, I_onset=sol.I_onset)


def mol_diffrax(
    surface: SurfaceLaw,
    t_h,
    time_scale,
    op: RadialOperator | None = None,
    *,
    rtol: float = 1e-7,
    atol: float = 1e-10,
    max_steps: int = 16384,
    adjoint: str = "forward",
    basis: str = "modal",
    solver=None,
) -> KineticsSolution:
    """Integrate the MOL kinetics with an implicit adaptive solver (Kvaerno5 + PID).

    Args:
        surface: the surface law (a :class:`SurfaceLaw` called with hours); its
            ``jump_times()`` are stepped to exactly.
        t_h: output times (T,) in hours, ascending, ≥ 0.
        time_scale: ``R²/D`` in hours (``s = t/time_scale``); 1 when ``t_h`` is already a
            diffusion clock (a drying schedule, design eq. SC1).
        op: the MOL operator (default 64 cells).
        rtol, atol: tolerances of the PID step-size controller.
        max_steps: step budget; exceeding it marks the solution as failed.
        adjoint: ``"forward"`` (forward-mode sensitivities, best with few parameters, and
            needed for ``jax.jvp``/``jacfwd``) or ``"reverse"`` (checkpointed reverse mode).
        basis: ``"modal"`` (diagonal system, fast) or ``"nodal"`` (dense operator, the
            independent reference); see the module docstring.
        solver: a diffrax solver (default ``Kvaerno5()``; in the modal basis with a
            diagonal linear solve).

    Returns:
        A :class:`KineticsSolution` with dimensionless radii ``r = ρ``. A failed solve is
        not an exception: ``ok`` is ``False`` and the outputs are NaN, so that a sampler can
        reject the proposal.
    """
    op = radial_operator() if op is None else op
    t = jnp.atleast_1d(jnp.asarray(t_h, dtype=float))
    s_out = t / time_scale
    jumps = surface.jump_times()
    jump_ts = None if jumps is None else jumps / time_scale
    controller = diffrax.PIDController(rtol=rtol, atol=atol)
    if jump_ts is not None:
        controller = diffrax.ClipStepSizeController(controller, jump_ts=jump_ts)
    adjoints = {"forward": diffrax.ForwardMode, "reverse": diffrax.RecursiveCheckpointAdjoint}
    if adjoint not in adjoints:
        raise UserError(f"adjoint must be 'forward' or 'reverse', got {adjoint!r}")
    if basis == "modal":
        term, args = _MODAL_TERM, (op.mu, _modal_input(op), surface, time_scale)
        solver = _modal_solver() if solver is None else solver
    elif basis == "nodal":
        term, args = _TERM, (op.A, op.e, surface, time_scale)
        solver = diffrax.Kvaerno5() if solver is None else solver
    else:
        raise UserError(f"basis must be 'modal' or 'nodal', got {basis!r}")
    s1 = s_out[-1]
    sol = diffrax.diffeqsolve(
        term,
        solver,
        t0=0.0,
        t1=s1,
        dt0=jnp.clip(0.1 * s1, 1e-12, 1e-4),
        y0=jnp.zeros(op.n),
        args=args,
        saveat=diffrax.SaveAt(ts=s_out),
        stepsize_controller=controller,
        adjoint=adjoints[adjoint](),
        max_steps=max_steps,
        throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    ys = sol.ys @ op.P.T if basis == "modal" else sol.ys
    g = surface(t)
    field = jnp.concatenate([ys, g[:, None]], axis=-1)
    field = jnp.where(ok, field, jnp.nan)
    return KineticsSolution(t=t, I_c=field @ op.weights, field=field, r=op.rho, ok=ok)


def _modal_input(op: RadialOperator):
    """``P⁻¹e = Qᵀ M^{1/2} e``: the surface coupling of each mode."""
    # P⁻¹ = Qᵀ M^{1/2} and P = M^{-1/2} Q, so P⁻¹ = Pᵀ M with M = diag(V) = diag(w/2).
    return op.P.T @ (0.5 * op.weights[:-1] * op.e)
